"""The collection daemon: grid planning, capture, crash-safe shards and the round state machine."""
