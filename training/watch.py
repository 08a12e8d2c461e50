"""``ssvtp train --watch``: train the next version when enough new acknowledged data exists.

Each poll lists the finished shards (``DATA/shards/*.mcap``; ``*.mcap.inprogress`` is being
written and never counts) and counts the samples of those whose sha256 is not in the latest
version's lineage (nor in the last declined attempt). When that count reaches ``min_new``, it
freezes a new dataset version of every finished shard, continues from the latest version's
weights and publishes the result if :mod:`training.gate` says it did not regress. With nothing
new, nothing is trained and nothing is published.

Finished shards are immutable, so each file's sha256 and sample count are computed once and
cached by (size, mtime).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from dataset.manifest import sha256_file
from dataset.reader import index_shard
from schemas.shards import SHARD_DIR, SHARD_SUFFIX
from schemas.training import TrainingConfig
from training.data import build_training_data, dataset_version
from training.runs import RunResult, latest_manifest, load_parent, train_version


@dataclass(frozen=True)
class ShardState:
    name: str
    sha256: str
    samples: int


class ShardScanner:
    """The finished shards of a data directory, hashed once each."""

    def __init__(self, data_dir: Path) -> None:
        self.folder = data_dir / SHARD_DIR
        self._known: dict[str, tuple[int, int, ShardState]] = {}

    def scan(self) -> list[ShardState]:
        found = []
        for path in sorted(self.folder.glob(f"*{SHARD_SUFFIX}")):
            try:
                stat = path.stat()
            except FileNotFoundError:
                continue
            known = self._known.get(path.name)
            if known is not None and known[:2] == (stat.st_size, stat.st_mtime_ns):
                found.append(known[2])
                continue
            index = index_shard(path)
            if not index.finished:
                continue  # no summary yet: not a version's material (create_version refuses it)
            state = ShardState(path.name, sha256_file(path), len(index.refs))
            self._known[path.name] = (stat.st_size, stat.st_mtime_ns, state)
            found.append(state)
        return found


def new_samples(shards: list[ShardState], seen: set[str]) -> int:
    return sum(s.samples for s in shards if s.sha256 not in seen)


@dataclass
class WatchOptions:
    data_dir: Path
    registry: str | Path
    runs_root: Path
    cache: Path
    min_new: int
    interval_s: float
    tolerance: float
    token: str | None = None
    progress: bool = False
    test_fraction: float = 0.1


Log = Callable[[str, RunResult | None], None]


def watch(
    config: TrainingConfig,
    options: WatchOptions,
    stop: threading.Event,
    log: Log,
    busy: threading.Event | None = None,
) -> None:
    """Poll until ``stop`` is set. ``busy`` is set while a run is in progress, so the caller's
    signal handler knows to interrupt it (its training state on disk resumes it)."""
    busy = busy or threading.Event()
    scanner = ShardScanner(options.data_dir)
    declined: set[str] = set()  # the shards of the last declined attempt: wait for K more
    last_count: int | None = None
    while not stop.is_set():
        latest = latest_manifest(options.registry)
        seen = {s.sha256 for s in latest.dataset.shards} if latest is not None else set()
        shards = scanner.scan()
        count = new_samples(shards, seen | declined)
        if count < options.min_new:
            if count != last_count:
                base = latest.version if latest is not None else "an empty registry"
                log(
                    f"waiting: {count} new acknowledged samples beyond {base}, "
                    f"{options.min_new} needed",
                    None,
                )
                last_count = count
            stop.wait(options.interval_s)
            continue
        last_count = None
        base = latest.version if latest is not None else "scratch"
        log(f"{count} new acknowledged samples: training from {base}", None)
        busy.set()
        try:
            manifest = dataset_version(
                options.data_dir, test_fraction=options.test_fraction, progress=options.progress
            )
            built = build_training_data(config, options.data_dir, manifest)
            try:
                parent = None
                if latest is not None:
                    parent = load_parent(options.registry, latest.version, options.cache)
                result = train_version(
                    config,
                    built,
                    options.registry,
                    options.runs_root,
                    parent=parent,
                    tolerance=options.tolerance,
                    token=options.token,
                )
            finally:
                built.reader.close()
        finally:
            busy.clear()
        if result.published is None:
            declined = {s.sha256 for s in manifest.shards}
            log(f"not published: {result.decision.reason}", result)
        else:
            declined = set()
            log(f"published {result.published.version}: {result.decision.reason}", result)
