"""One module per ``ssvtp`` subcommand; each defines ``register(subparsers)``."""
