"""Tar archives of a version, generated from the files themselves, and releases.

An archive is laid out in advance as segments (tar headers, file bodies, padding), so its exact
size is known before the first byte is sent, any byte range can be produced (a download can
resume), and streaming it needs no copy of the data in memory or on disk. The headers carry
fixed owners and the manifest's creation time, so the same version always gives the same bytes.

Extracting ``ssvtp-dataset-<id>.tar`` gives ``ssvtp-dataset-<id>/``, itself a data directory
(``datasets/<id>/manifest.json`` + the shards at their manifest paths): ``ssvtp serve --data``
mirrors it, the trainer reads it.

A release is a folder of self-contained parts (each a tar with the manifest, the dataset card
and whole shards: a missing part loses its shards only, never the rest, unlike split archives),
``SHA256SUMS`` and ``DATASET_CARD.md``.
"""

from __future__ import annotations

import os
import shutil
import tarfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from pydantic import BaseModel
from tqdm import tqdm  # type: ignore[import-untyped]

from dataset.errors import DatasetError, IntegrityError
from dataset.manifest import (
    DATASETS_DIR,
    MANIFEST_NAME,
    Manifest,
    ShardEntry,
    manifest_bytes,
    sha256_file,
)
from dataset.versions import DatasetStore

BLOCK = 512
# One read of a streamed archive: what a connection holds in memory at a time, and a thread hop
# each; 1 MiB measured 0.67x nginx at 16 clients against 0.74x for 4 MiB (BENCHMARKS.md), and
# 4 MiB per slow reader is what grew the server by a gigabyte under 200 of them.
READ_SIZE = 1024 * 1024
CARD_NAME = "DATASET_CARD.md"


@dataclass(frozen=True)
class Segment:
    data: bytes | None  # in-memory bytes (headers, padding, manifest) ...
    path: Path | None  # ... or a file region [0, length)
    length: int


@dataclass(frozen=True)
class FileRegion:
    """``length`` bytes of ``path`` from ``offset``: read by :meth:`read`, which opens and
    closes the file, so a stream dropped between two reads holds no descriptor."""

    path: Path
    offset: int
    length: int

    def read(self) -> bytes:
        with self.path.open("rb") as f:
            f.seek(self.offset)
            piece = f.read(self.length)
        if len(piece) != self.length:
            raise IntegrityError(f"{self.path} is shorter than its manifest says")
        return piece


class ArchivePlan:
    """The byte layout of one tar archive."""

    def __init__(self, segments: Sequence[Segment]) -> None:
        self.segments = list(segments)
        self.size = sum(s.length for s in self.segments)

    def pieces(self, start: int = 0, end: int | None = None) -> Iterator[bytes | FileRegion]:
        """The bytes [start, end) as in-memory pieces and file regions of at most READ_SIZE."""
        end = self.size if end is None else end
        offset = 0
        for segment in self.segments:
            seg_start, seg_end = offset, offset + segment.length
            offset = seg_end
            lo, hi = max(start, seg_start), min(end, seg_end)
            if lo >= hi:
                continue
            if segment.data is not None:
                yield segment.data[lo - seg_start : hi - seg_start]
                continue
            assert segment.path is not None
            for position in range(lo - seg_start, hi - seg_start, READ_SIZE):
                yield FileRegion(segment.path, position, min(READ_SIZE, hi - seg_start - position))

    def iter_bytes(self, start: int = 0, end: int | None = None) -> Iterator[bytes]:
        """The bytes [start, end); a file that shrank since the plan was made raises, so a
        client never gets a silently short member."""
        for piece in self.pieces(start, end):
            yield piece.read() if isinstance(piece, FileRegion) else piece


def archive_root(manifest: Manifest) -> str:
    return f"ssvtp-dataset-{manifest.id}"


def _header(name: str, size: int, mtime: int) -> bytes:
    info = tarfile.TarInfo(name)
    info.size = size
    info.mtime = mtime
    info.mode = 0o644
    info.uid = info.gid = 0
    info.uname = info.gname = ""
    return info.tobuf(format=tarfile.PAX_FORMAT, encoding="utf-8", errors="strict")


def _padding(size: int) -> int:
    return (-size) % BLOCK


def plan_archive(
    store: DatasetStore,
    manifest: Manifest,
    shards: Sequence[ShardEntry] | None = None,
    extra: Sequence[tuple[str, bytes]] = (),
) -> ArchivePlan:
    """The archive of ``manifest`` (all its shards unless ``shards`` is given)."""
    root = archive_root(manifest)
    mtime = int(manifest.created_unix)
    segments: list[Segment] = []

    def add_bytes(name: str, data: bytes) -> None:
        segments.append(Segment(_header(f"{root}/{name}", len(data), mtime), None, 0))
        segments.append(Segment(data + b"\0" * _padding(len(data)), None, 0))

    add_bytes(f"{DATASETS_DIR}/{manifest.id}/{MANIFEST_NAME}", manifest_bytes(manifest))
    for name, data in extra:
        add_bytes(name, data)
    for entry in manifest.shards if shards is None else shards:
        path = store.file_path(manifest, entry.path)
        if path is None:
            raise IntegrityError(f"version {manifest.id}: {entry.path} is missing")
        size = path.stat().st_size
        if size != entry.bytes:
            raise IntegrityError(
                f"version {manifest.id}: {entry.path} is {size} bytes, the manifest says "
                f"{entry.bytes}"
            )
        segments.append(Segment(_header(f"{root}/{entry.path}", size, mtime), None, 0))
        segments.append(Segment(None, path, size))
        if _padding(size):
            segments.append(Segment(b"\0" * _padding(size), None, 0))
    segments.append(Segment(b"\0" * (2 * BLOCK), None, 0))  # end-of-archive marker
    return ArchivePlan(
        [Segment(s.data, s.path, len(s.data) if s.data is not None else s.length) for s in segments]
    )


# --- releases -----------------------------------------------------------------------------------


class ReleaseReport(BaseModel):
    version: str
    out: str
    parts: list[str]
    sha256: dict[str, str]
    card: str


def dataset_card(manifest: Manifest, license_name: str, collected: str) -> str:
    stats = manifest.statistics
    lines = [
        f"# SSVTP dataset {manifest.id}",
        "",
        f"- Pairs: {manifest.samples} ({stats.train_samples} train, "
        f"{stats.test_samples} held out by round)",
        f"- Shards: {len(manifest.shards)} MCAP files, {manifest.total_bytes} bytes",
        f"- Rounds: {len(stats.rounds)} (held out: {manifest.splits.test}; rule: "
        f"{manifest.splits.rule})",
        f"- Source: {manifest.source}; samples without poses: {stats.imported_samples}",
        f"- Licence: {license_name}",
        "",
        "## How it was collected",
        "",
        collected,
        "",
        "## Contents",
        "",
        "Each shard is an MCAP file (zstd chunks) with foxglove.RawImage camera (mono8) and",
        "tactile (rgb8, 320 x 240) images, foxglove.PoseInFrame poses and a JSON /sample record",
        "per pair; it opens in Foxglove as it is. `datasets/<id>/manifest.json` lists every",
        "shard with its sha256; the version id is a hash of the manifest's content.",
        "",
        "## Counts per round",
        "",
        "| round | surface | pairs | split |",
        "|---|---|---|---|",
        *[f"| {r.round} | {r.surface} | {r.samples} | {r.split} |" for r in stats.rounds],
    ]
    if stats.force_n is not None:
        f = stats.force_n
        lines += [
            "",
            f"Contact force: mean {f.mean} N, std {f.std} N, range {f.min}-{f.max} N.",
        ]
    if stats.camera is not None and stats.tactile is not None:
        lines += [
            "",
            f"Train-split pixel statistics (0-1): camera mean {stats.camera.mean} std "
            f"{stats.camera.std}; tactile mean {stats.tactile.mean} std {stats.tactile.std}.",
        ]
    return "\n".join(lines) + "\n"


DEFAULT_COLLECTED = (
    "An arm moved a grayscale camera and a DIGIT tactile sensor over a jittered 2 cm grid on "
    "deformable surfaces; at each point it took a close-up camera image, moved the sensor over "
    "the same spot and pressed to about 20 N (see the rig metadata in each shard)."
)


def release(
    store: DatasetStore,
    manifest: Manifest,
    out: Path,
    *,
    license_name: str = "unspecified",
    collected: str = DEFAULT_COLLECTED,
    part_bytes: int = 2 * 1024**3,
    progress: bool = False,
) -> ReleaseReport:
    """Freeze ``manifest`` into self-contained tar parts + SHA256SUMS + DATASET_CARD.md."""
    if out.exists():
        raise DatasetError(f"{out} exists; a release goes into a new folder")
    card = dataset_card(manifest, license_name, collected)
    groups: list[list[ShardEntry]] = [[]]
    size = 0
    for entry in manifest.shards:
        if groups[-1] and size + entry.bytes > part_bytes:
            groups.append([])
            size = 0
        groups[-1].append(entry)
        size += entry.bytes
    tmp = out.with_name(f".{out.name}.partial")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    names: list[str] = []
    bar = tqdm(
        total=manifest.total_bytes, desc="release", unit="B", unit_scale=True, disable=not progress
    )
    for k, group in enumerate(groups):
        name = f"{archive_root(manifest)}.part{k + 1:02d}of{len(groups):02d}.tar"
        plan = plan_archive(store, manifest, group, extra=[(CARD_NAME, card.encode())])
        with (tmp / name).open("xb") as f:
            for piece in plan.iter_bytes():
                f.write(piece)
                bar.update(len(piece))
            f.flush()
            os.fsync(f.fileno())
        names.append(name)
    bar.close()
    sums = {name: sha256_file(tmp / name) for name in names}
    (tmp / "SHA256SUMS").write_text("".join(f"{h}  {n}\n" for n, h in sums.items()))
    (tmp / CARD_NAME).write_text(card)
    tmp.rename(out)
    return ReleaseReport(
        version=manifest.id, out=str(out), parts=names, sha256=sums, card=str(out / CARD_NAME)
    )
