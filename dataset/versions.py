"""Dataset versions under ``DATA_DIR/datasets/<id>/manifest.json``: create, list, open, verify.

A version names immutable files by sha256. Creating one hashes the finished shards, splits them
by round and computes the statistics; the manifest is written atomically and creating the same
content again returns the same id without rewriting anything.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from pydantic import BaseModel
from tqdm import tqdm  # type: ignore[import-untyped]

from dataset.errors import DatasetError, IntegrityError, ShardReadError, VersionNotFoundError
from dataset.manifest import (
    DATASETS_DIR,
    MANIFEST_NAME,
    VERSION_ID,
    Manifest,
    ShardEntry,
    manifest_bytes,
    parse_manifest,
    sha256_file,
    version_id,
)
from dataset.reader import (
    U8,
    ShardIndex,
    ShardReader,
    data_dir_shards,
    decode_image,
    index_shard,
)
from dataset.splits import split_rounds
from dataset.stats import compute_statistics
from schemas.files import atomic_write_bytes
from schemas.shard_scan import scan_shard
from schemas.shards import SHARD_SUFFIX, TOPIC_CAMERA_IMAGE, TOPIC_TACTILE_IMAGE, SampleRecord

ALIGNMENT_TOLERANCE_M = 1e-3
IMPORTS_DIR = (
    "imports"  # imported shards live here, never in shards/ (the collector resumes from that)
)


class DatasetStore:
    """The versions of one data directory."""

    def __init__(self, data_dir: Path) -> None:
        self.data_dir = data_dir
        self.root = data_dir / DATASETS_DIR

    def manifest_path(self, vid: str) -> Path:
        if not VERSION_ID.match(vid):
            raise VersionNotFoundError(f"{vid!r} is not a dataset version id (16 hex digits)")
        return self.root / vid / MANIFEST_NAME

    def ids(self) -> list[str]:
        if not self.root.is_dir():
            return []
        return sorted(
            p.name for p in self.root.iterdir() if VERSION_ID.match(p.name) and p.is_dir()
        )

    def load(self, vid: str) -> Manifest:
        path = self.manifest_path(vid)
        try:
            data = path.read_bytes()
        except FileNotFoundError:
            raise VersionNotFoundError(
                f"no dataset version {vid} in {self.data_dir} (known: {', '.join(self.ids())})"
            ) from None
        manifest = parse_manifest(data, str(path))
        if manifest.id != vid:
            raise IntegrityError(f"{path} holds version {manifest.id}, not {vid}")
        return manifest

    def manifests(self) -> list[Manifest]:
        found = []
        for vid in self.ids():
            try:
                found.append(self.load(vid))
            except DatasetError:
                continue  # a broken version is reported by verify, not by listing
        return sorted(found, key=lambda m: (m.created_unix, m.id))

    def latest(self) -> Manifest:
        manifests = self.manifests()
        if not manifests:
            raise VersionNotFoundError(
                f"no dataset versions in {self.data_dir}; create one with `ssvtp dataset create`"
            )
        return manifests[-1]

    def resolve(self, vid: str) -> Manifest:
        """An id, a unique id prefix, or 'latest'."""
        if vid == "latest":
            return self.latest()
        if VERSION_ID.match(vid):
            return self.load(vid)
        matches = [i for i in self.ids() if vid and i.startswith(vid)]
        if len(matches) == 1:
            return self.load(matches[0])
        raise VersionNotFoundError(
            f"no unique dataset version {vid!r} in {self.data_dir} (known: {', '.join(self.ids())})"
        )

    def file_path(self, manifest: Manifest, relative: str) -> Path | None:
        """The file of a manifest entry, or None: only names in the manifest, only inside the
        data directory (symlinks resolved), only regular files."""
        if manifest.shard(relative) is None:
            return None
        root = self.data_dir.resolve()
        path = (root / relative).resolve()
        if not path.is_relative_to(root) or not path.is_file():
            return None
        return path

    def reader(self, manifest: Manifest, check_sizes: bool = True) -> ShardReader:
        indexes: list[ShardIndex] = []
        for i, entry in enumerate(manifest.shards):
            path = self.file_path(manifest, entry.path)
            if path is None:
                raise IntegrityError(f"version {manifest.id}: {entry.path} is missing")
            if check_sizes and path.stat().st_size != entry.bytes:
                raise IntegrityError(
                    f"version {manifest.id}: {entry.path} is {path.stat().st_size} bytes, "
                    f"the manifest says {entry.bytes}; run `ssvtp dataset verify`"
                )
            index = index_shard(path, i)
            if len(index.refs) != entry.samples:
                raise IntegrityError(
                    f"version {manifest.id}: {entry.path} holds {len(index.refs)} samples, "
                    f"the manifest says {entry.samples}"
                )
            indexes.append(index)
        return ShardReader(indexes)


def _relative(data_dir: Path, path: Path) -> str:
    try:
        return path.resolve().relative_to(data_dir.resolve()).as_posix()
    except ValueError:
        raise DatasetError(f"{path} is not inside the data directory {data_dir}") from None


def create_version(
    data_dir: Path,
    shard_paths: Sequence[Path] | None = None,
    *,
    test_rounds: Sequence[int] | None = None,
    test_fraction: float = 0.1,
    seed: int = 0,
    description: str = "",
    progress: bool = False,
) -> tuple[Manifest, bool]:
    """Freeze the finished shards (default: all of ``DATA_DIR/shards``) into a version.

    Returns (manifest, created): created is False when the same content already existed.
    """
    paths = list(shard_paths) if shard_paths is not None else data_dir_shards(data_dir, False)
    paths = [p for p in paths if p.name.endswith(SHARD_SUFFIX)]
    if not paths:
        raise DatasetError(f"no finished shards to version in {data_dir}")
    store = DatasetStore(data_dir)
    indexes = [index_shard(p, i) for i, p in enumerate(paths)]
    for index in indexes:
        if not index.finished:
            raise DatasetError(f"{index.path} is unfinished; a version holds finished shards only")
    # each rig numbers its own samples: an id may repeat in another rig's folder (several rigs
    # under one S3 prefix), never within one folder
    seen: dict[tuple[Path, str], Path] = {}
    for index in indexes:
        for ref in index.refs:
            key = (index.path.parent, ref.sample_id)
            if key in seen:
                raise IntegrityError(
                    f"sample {ref.sample_id} is in both {seen[key]} and {index.path}"
                )
            seen[key] = index.path
    bar = tqdm(total=len(paths), desc="hashing shards", unit="shard", disable=not progress)
    entries: list[ShardEntry] = []
    for index in indexes:
        digest = sha256_file(index.path)
        twin = next((e.path for e in entries if e.sha256 == digest), None)
        if twin is not None:
            raise IntegrityError(f"{index.path} is the same file as {twin}: a shard counts once")
        entries.append(
            ShardEntry(
                path=_relative(data_dir, index.path),
                sha256=digest,
                bytes=index.path.stat().st_size,
                samples=len(index.refs),
                rounds=sorted({ref.round for ref in index.refs}),
            )
        )
        bar.update()
    bar.close()
    reader = ShardReader(indexes)
    splits = split_rounds(reader.rounds(), test_fraction, seed, test_rounds)

    def items() -> Iterator[tuple[SampleRecord, U8, U8]]:
        for i in tqdm(range(len(reader)), desc="statistics", unit="pair", disable=not progress):
            camera, tactile, record = reader.images(i)
            yield record, camera, tactile

    statistics = compute_statistics(items(), splits.test)
    reader.close()
    sources = {"imported" if e.path.startswith(IMPORTS_DIR + "/") else "collected" for e in entries}
    document = Manifest(
        id="0" * 16,
        created_unix=time.time(),
        description=description,
        source="mixed" if len(sources) > 1 else sources.pop(),
        shards=entries,
        splits=splits,
        statistics=statistics,
    )
    vid = version_id(document.model_dump(mode="json"))
    manifest = document.model_copy(update={"id": vid})
    path = store.manifest_path(vid)
    if path.exists():
        return store.load(vid), False
    atomic_write_bytes(path, manifest_bytes(manifest))
    return manifest, True


# --- verify -----------------------------------------------------------------------------------


class ShardCheck(BaseModel):
    path: str
    ok: bool
    samples: int
    problems: list[str]


class VerifyReport(BaseModel):
    version: str | None
    ok: bool
    shards: list[ShardCheck]
    samples: int

    @property
    def problems(self) -> list[str]:
        return [f"{s.path}: {p}" for s in self.shards for p in s.problems]


@dataclass
class _Checker:
    problems: list[str] = field(default_factory=list)

    def __call__(self, ok: bool, message: str) -> None:
        if not ok:
            self.problems.append(message)


def verify_shard(path: Path, entry: ShardEntry | None = None) -> ShardCheck:
    """sha256 and size (against the manifest), readability with CRCs, alignment of every pair."""
    check = _Checker()
    name = entry.path if entry is not None else str(path)
    if not path.is_file():
        return ShardCheck(path=name, ok=False, samples=0, problems=["missing"])
    if entry is not None:
        size = path.stat().st_size
        check(size == entry.bytes, f"{size} bytes, the manifest says {entry.bytes}")
        digest = sha256_file(path)
        check(digest == entry.sha256, f"sha256 {digest} != manifest {entry.sha256}")
    try:
        scan = scan_shard(path, keep_payloads=True, validate_crcs=True)
    except Exception as err:  # a CRC mismatch, or a record that does not parse
        return ShardCheck(
            path=name, ok=False, samples=0, problems=[*check.problems, f"unreadable: {err}"]
        )
    check(scan.finished, f"unfinished ({scan.tail_error or 'no footer'})")
    check(scan.rig is not None and scan.round is not None, "no rig/round metadata")
    if entry is not None:
        check(
            len(scan.samples) == entry.samples,
            f"{len(scan.samples)} samples, the manifest says {entry.samples}",
        )
    try:
        index = index_shard(path)
        check(
            len(index.refs) == len(scan.samples),
            f"the summary indexes {len(index.refs)} samples, the file holds {len(scan.samples)}",
        )
    except ShardReadError as err:
        check(False, str(err))
    rig = scan.rig
    for sample in scan.samples:
        record = sample.record
        where = f"sample {record.sample_id}"
        try:
            camera = decode_image(sample.payloads[TOPIC_CAMERA_IMAGE])
            tactile = decode_image(sample.payloads[TOPIC_TACTILE_IMAGE])
        except Exception as err:
            check(False, f"{where}: image does not decode: {err}")
            continue
        if rig is not None:
            check(
                camera.shape == tuple(rig.camera_shape),
                f"{where}: camera {camera.shape}, the rig metadata says {rig.camera_shape}",
            )
            check(
                tactile.shape == tuple(rig.tactile_shape),
                f"{where}: tactile {tactile.shape}, the rig metadata says {rig.tactile_shape}",
            )
        if scan.round is not None:
            check(
                record.round == scan.round.round,
                f"{where}: round {record.round} in a shard of round {scan.round.round}",
            )
        if record.measured:
            check(record.quality.aligned is not False, f"{where}: flagged as misaligned")
            offset = record.camera_pose.distance_xy(record.tactile_pose)
            check(
                offset <= ALIGNMENT_TOLERANCE_M,
                f"{where}: camera and tactile centres {offset * 1000:.2f} mm apart",
            )
            check(
                record.tactile_timestamp_ns >= record.camera_timestamp_ns,
                f"{where}: tactile frame older than the camera frame",
            )
    return ShardCheck(
        path=name, ok=not check.problems, samples=len(scan.samples), problems=check.problems
    )


def verify_version(
    store: DatasetStore,
    manifest: Manifest,
    on_shard: Callable[[ShardCheck], None] | None = None,
) -> VerifyReport:
    checks = []
    for entry in manifest.shards:
        path = store.file_path(manifest, entry.path)
        result = verify_shard(path if path is not None else store.data_dir / entry.path, entry)
        checks.append(result)
        if on_shard is not None:
            on_shard(result)
    return VerifyReport(
        version=manifest.id,
        ok=all(c.ok for c in checks),
        shards=checks,
        samples=sum(c.samples for c in checks),
    )


def verify_paths(
    paths: Sequence[Path], on_shard: Callable[[ShardCheck], None] | None = None
) -> VerifyReport:
    checks = []
    for path in paths:
        result = verify_shard(path)
        checks.append(result)
        if on_shard is not None:
            on_shard(result)
    return VerifyReport(
        version=None,
        ok=all(c.ok for c in checks),
        shards=checks,
        samples=sum(c.samples for c in checks),
    )
