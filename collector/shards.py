"""Repair of what a crash left unfinished: every ``.inprogress`` shard becomes a finished one.

At start-up :func:`repair_unfinished` copies the complete samples of every ``.inprogress`` file
into a finished, indexed file and atomically replaces it. The writer itself is
:class:`schemas.shard_writer.ShardWriter`.
"""

from __future__ import annotations

from pathlib import Path

from schemas.files import fsync_dir
from schemas.shard_scan import ShardScan, scan_shard
from schemas.shard_writer import ShardWriter
from schemas.shards import INPROGRESS_SUFFIX, SHARD_SUFFIX


def unfinished_shards(directory: Path) -> list[Path]:
    return sorted(directory.glob(f"*{INPROGRESS_SUFFIX}"))


def repair_unfinished(directory: Path) -> list[tuple[Path, int]]:
    """Finish every ``.inprogress`` shard in ``directory`` from its complete samples.

    Returns (final path, samples kept) per repaired file. A file whose finished twin already
    exists was repaired before a crash cut the clean-up short: the twin holds everything, so the
    leftover is removed. A file with no round metadata (killed before its first commit) is
    removed: it can hold no acknowledged sample.
    """
    repaired: list[tuple[Path, int]] = []
    for partial in unfinished_shards(directory):
        final = partial.with_name(partial.name[: -len(INPROGRESS_SUFFIX)] + SHARD_SUFFIX)
        if final.exists():
            partial.unlink()
            continue
        scan = scan_shard(partial)
        if scan.rig is None or scan.round is None:
            partial.unlink()
            fsync_dir(directory)
            continue
        _rewrite(scan, final)
        partial.unlink()
        fsync_dir(directory)
        repaired.append((final, len(scan.samples)))
    for leftover in directory.glob("*.mcap.repair"):
        leftover.unlink()
    return repaired


def _rewrite(scan: ShardScan, final: Path) -> None:
    assert scan.rig is not None and scan.round is not None
    temp = final.with_name(final.name + ".repair")
    temp.unlink(missing_ok=True)
    writer = ShardWriter(final)
    writer.path = temp  # write beside the final name, then rename over it
    writer.start(scan.rig, scan.round)
    if scan.background is not None:
        writer.write_background(scan.background, scan.background_log_time_ns)
    for sample in scan.samples:
        writer.write_sample(sample.record, sample.payloads)
    for skip in scan.skips:
        writer.write_skip(skip)
    writer.finish()
