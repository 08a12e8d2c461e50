"""Start-up repair of the shard folder: unfinished shards are finished, damaged ones recovered.

Nothing is ever deleted that could hold an acknowledged sample:

- an ``.inprogress`` shard (a crash cut it short) is read by :func:`recover_shard`, and its
  complete samples are copied into a finished, indexed file that takes the finished name;
- a file with damage beyond a torn last record (a chunk failing its CRC, bytes that do not parse,
  a lost start, garbage after the end), and a finished-named file that does not open, is moved
  unchanged into ``shards/quarantine/``; whatever the careful linear read still vouches for is
  copied into a finished shard of the same name. The collector raises a fault prompt for it;
- the only files removed are an ``.inprogress`` file holding nothing but a valid, torn beginning
  (killed before its first commit, so nothing in it was ever acknowledged) and one whose finished
  twin, left by a repair that a crash interrupted, holds every one of its samples.

A damaged file may have lost its rig and round records; ``fallback`` then supplies them (the
collector takes the round's from a sibling shard or rebuilds it from the configuration). The
writer itself is :class:`schemas.shard_writer.ShardWriter`.
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from schemas.files import fsync_dir
from schemas.shard_scan import ShardScan, recover_shard, scan_shard
from schemas.shard_writer import ShardWriter
from schemas.shards import (
    INPROGRESS_SUFFIX,
    QUARANTINE_DIR,
    SHARD_SUFFIX,
    RigMetadata,
    RoundMetadata,
    SampleRecord,
    parse_shard_name,
)

# (path of the damaged file, its round, the samples recovered) -> rig and round records
MetadataFallback = Callable[
    [Path, int, Sequence[SampleRecord]], tuple[RigMetadata, RoundMetadata] | None
]


@dataclass(frozen=True)
class Repair:
    """What start-up did with one file."""

    name: str  # the file as it was found
    final: Path | None  # the finished shard now holding what was recovered; None: nothing
    kept: int  # samples in ``final``
    damage: tuple[str, ...] = ()  # empty for an ordinary torn tail
    quarantined: Path | None = None  # where the original now lies, unchanged

    def describe(self) -> str:
        kept = f"{self.kept} samples recovered into {self.final.name}" if self.final else None
        if not self.damage:
            return f"repaired unfinished shard {self.name}: {self.kept} samples kept"
        where = f"moved to {QUARANTINE_DIR}/{self.quarantined.name}" if self.quarantined else "kept"
        return (
            f"shard {self.name} is damaged ({'; '.join(self.damage)}): {where}, "
            f"{kept or 'nothing in it could be recovered'}"
        )


def unfinished_shards(directory: Path) -> list[Path]:
    return sorted(directory.glob(f"*{INPROGRESS_SUFFIX}"))


def repair_unfinished(directory: Path, fallback: MetadataFallback | None = None) -> list[Repair]:
    """Finish every ``.inprogress`` shard in ``directory`` from what can be read of it."""
    repairs: list[Repair] = []
    for partial in unfinished_shards(directory):
        final = partial.with_name(partial.name[: -len(INPROGRESS_SUFFIX)] + SHARD_SUFFIX)
        scan = recover_shard(partial)
        if final.exists():
            repairs.extend(_leftover_of_repair(partial, final, scan))
        elif scan.empty and scan.round is None and not scan.damage:
            partial.unlink()  # killed before its first commit: a torn, valid beginning
            fsync_dir(directory)
        else:
            repairs.append(_recover_into(partial, final, scan, fallback))
    for leftover in directory.glob("*.mcap.repair"):
        leftover.unlink()  # a copy being written when a crash came; its source is still there
    return repairs


def recover_damaged(path: Path, why: str, fallback: MetadataFallback | None = None) -> Repair:
    """A finished-named file that does not open: quarantine it, recover what a scan reads."""
    scan = recover_shard(path)
    scan.damage.insert(0, why)
    if parse_shard_name(path.name) is None:
        scan.damage[0] = f"{why} (not named r<round>_p<part>{SHARD_SUFFIX})"
        return Repair(path.name, None, 0, tuple(scan.damage), quarantine(path))
    return _recover_into(path, path, scan, fallback)


def quarantine(path: Path, keep_original: bool = False) -> Path:
    """Move ``path`` (or, with ``keep_original``, hard-link it) into the quarantine folder
    beside it, under a new time-stamped name; returns where it now lies."""
    folder = path.parent / QUARANTINE_DIR
    folder.mkdir(exist_ok=True)
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    target = folder / f"{stamp}_{path.name}"
    n = 1
    while target.exists():
        n += 1
        target = folder / f"{stamp}-{n}_{path.name}"
    if keep_original:
        try:
            os.link(path, target)
        except OSError:  # a file system without hard links
            shutil.copy2(path, target)
    else:
        os.rename(path, target)
    fsync_dir(folder)
    fsync_dir(path.parent)
    return target


def _recover_into(
    original: Path, final: Path, scan: ShardScan, fallback: MetadataFallback | None
) -> Repair:
    """Copy what ``scan`` found into ``final``; quarantine ``original`` if anything was amiss."""
    damage = list(scan.damage)
    missing = scan.missing_sequences()
    if damage and missing:
        damage.append(f"samples {_ranges(missing)} of the shard lost")
    rig, round_meta = scan.rig, scan.round
    if rig is None or round_meta is None:
        round_index = _round_of(original, scan)
        rebuilt = None
        if fallback is not None and round_index is not None:
            rebuilt = fallback(original, round_index, [s.record for s in scan.samples])
        if rebuilt is None:
            damage.append("its rig and round records are lost")
            return Repair(original.name, None, 0, tuple(damage), quarantine(original))
        damage.append("its rig and round records were lost and are rebuilt")
        rig, round_meta = rig or rebuilt[0], round_meta or rebuilt[1]
    held = quarantine(original, keep_original=True) if damage else None
    _rewrite(scan, rig, round_meta, final)  # atomically takes the name (replacing a damaged one)
    if original != final:
        original.unlink()
    fsync_dir(final.parent)
    return Repair(original.name, final, len(scan.samples), tuple(damage), held)


def _leftover_of_repair(partial: Path, final: Path, scan: ShardScan) -> list[Repair]:
    """``final`` exists beside ``partial``: a crash came between a repair's rename and its
    clean-up. The leftover goes only if the finished twin holds every one of its samples."""
    try:
        held = {s.record.sample_id for s in scan_shard(final, keep_payloads=False).samples}
    except Exception:  # an unreadable twin is load_index's to quarantine
        held = set()
    if not scan.damage and {s.record.sample_id for s in scan.samples} <= held:
        partial.unlink()
        fsync_dir(partial.parent)
        return []
    why = f"{final.name} exists beside it and lacks some of its samples"
    return [Repair(partial.name, None, 0, (*scan.damage, why), quarantine(partial))]


def _round_of(path: Path, scan: ShardScan) -> int | None:
    parsed = parse_shard_name(path.name)
    if parsed is not None:
        return parsed[0]
    return scan.samples[0].record.round if scan.samples else None


def _ranges(numbers: list[int]) -> str:
    return ", ".join(str(n) for n in numbers[:10]) + (" ..." if len(numbers) > 10 else "")


def _rewrite(scan: ShardScan, rig: RigMetadata, round_meta: RoundMetadata, final: Path) -> None:
    temp = final.with_name(final.name + ".repair")
    temp.unlink(missing_ok=True)
    writer = ShardWriter(final)
    writer.path = temp  # write beside the final name, then rename over it
    writer.start(rig, round_meta)
    if scan.background is not None:
        writer.write_background(scan.background, scan.background_log_time_ns)
    for sample in scan.samples:
        writer.write_sample(sample.record, sample.payloads)
    for skip in scan.skips:
        writer.write_skip(skip)
    writer.finish()
