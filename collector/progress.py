"""What the shards on disk hold: the single source of truth for resuming.

Finished shards are read through their summary (the ``ssvtp.contents`` and round metadata
records), so start-up does not decompress every image; a finished shard without that record
falls back to a linear scan. A file that does not read, or is not named like a shard, is listed
in :attr:`ShardIndex.unreadable` (for the collector to quarantine) instead of stopping the rest.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from mcap.reader import make_reader

from schemas.shard_scan import metadata_json, scan_shard
from schemas.shards import (
    METADATA_CONTENTS,
    METADATA_ROUND,
    SHARD_SUFFIX,
    RoundMetadata,
    ShardContents,
    parse_shard_name,
)


@dataclass
class RoundState:
    meta: RoundMetadata
    done: set[int] = field(default_factory=set)
    skipped: set[int] = field(default_factory=set)
    parts: list[int] = field(default_factory=list)

    @property
    def visited(self) -> set[int]:
        return self.done | self.skipped

    @property
    def complete(self) -> bool:
        return len(self.visited) >= self.meta.grid_points


@dataclass
class ShardIndex:
    rounds: dict[int, RoundState] = field(default_factory=dict)
    sample_ids: set[str] = field(default_factory=set)
    shards: int = 0
    duplicates: list[str] = field(default_factory=list)  # sample ids found twice (never expected)
    unreadable: list[tuple[Path, str]] = field(default_factory=list)  # (file, why)

    @property
    def acknowledged(self) -> int:
        return len(self.sample_ids)

    @property
    def skipped(self) -> int:
        return sum(len(r.skipped) for r in self.rounds.values())

    @property
    def last_round(self) -> RoundState | None:
        return self.rounds[max(self.rounds)] if self.rounds else None


def read_contents(path: Path) -> tuple[RoundMetadata, ShardContents] | None:
    with path.open("rb") as stream:
        reader = make_reader(stream)
        round_meta: RoundMetadata | None = None
        contents: ShardContents | None = None
        for record in reader.iter_metadata():
            if record.name == METADATA_ROUND:
                round_meta = RoundMetadata.model_validate(metadata_json(record))
            elif record.name == METADATA_CONTENTS:
                contents = ShardContents.model_validate(metadata_json(record))
    if round_meta is None or contents is None:
        return None
    return round_meta, contents


def contents_by_scan(path: Path) -> tuple[RoundMetadata, ShardContents] | None:
    scan = scan_shard(path, keep_payloads=False)
    if scan.round is None:
        return None
    contents = ShardContents(
        round=scan.round.round,
        sample_ids=[s.record.sample_id for s in scan.samples],
        grid_indices=[s.record.grid_index for s in scan.samples],
        skipped=[s.grid_index for s in scan.skips],
    )
    return scan.round, contents


def load_index(shard_dir: Path) -> ShardIndex:
    index = ShardIndex()
    for path in sorted(shard_dir.glob(f"*{SHARD_SUFFIX}")):
        name = parse_shard_name(path.name)
        if name is None:
            index.unreadable.append((path, "not a shard name"))
            continue
        try:
            found = read_contents(path) or contents_by_scan(path)
        except Exception as err:  # truncated, overwritten, not MCAP at all
            index.unreadable.append((path, f"does not open ({type(err).__name__}: {err})"))
            continue
        if found is None:
            index.unreadable.append((path, "holds no round record"))
            continue
        round_meta, contents = found
        index.shards += 1
        state = index.rounds.setdefault(round_meta.round, RoundState(meta=round_meta))
        state.parts.append(name[1])
        state.done.update(contents.grid_indices)
        state.skipped.update(contents.skipped)
        for sample_id in contents.sample_ids:
            if sample_id in index.sample_ids:
                index.duplicates.append(sample_id)
            index.sample_ids.add(sample_id)
    return index
