"""Dataset versions from the shards every rig stored under one S3 prefix.

``ssvtp dataset create s3://bucket/prefix --data DIR`` (and ``ssvtp train --source ...``)
lists ``prefix/<rig id>/*.mcap``, copies each object into ``DIR/s3/<bucket>/<key>`` (once:
an object whose size and ETag match the copy made before is not fetched again), checks every
copy's sha256 against the sha256 the rig uploaded it with (``x-amz-meta-sha256``) and refuses
a corrupted object by name, then makes a version of those files as of a local data directory:
manifest paths ``s3/<bucket>/<key>``, sha256s as always. A path of that form names its object,
so a server holding only the manifest can serve the shards from the bucket
(:func:`open_object_range`).
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Any

from tqdm import tqdm  # type: ignore[import-untyped]

from dataset.errors import DatasetError, IntegrityError
from dataset.manifest import Manifest
from dataset.versions import create_version
from schemas.files import atomic_write_bytes, fsync_dir
from schemas.object_store import SHA256_METADATA, S3Location, rig_shard_key, s3_client

MIRROR_DIR = "s3"
SYNCED_JSON = ".synced.json"  # key -> {etag, bytes, sha256} of the copies already made
CHUNK = 4 * 1024 * 1024


@dataclass(frozen=True)
class StoredShard:
    rig: str
    key: str
    size: int
    etag: str


def mirror_path(data_dir: Path, bucket: str, key: str) -> Path:
    return data_dir / MIRROR_DIR / bucket / PurePosixPath(key)


def object_of(manifest_path: str) -> tuple[str, str] | None:
    """(bucket, key) of a manifest path ``s3/<bucket>/<key>``, or None for a local one."""
    parts = PurePosixPath(manifest_path).parts
    if len(parts) < 3 or parts[0] != MIRROR_DIR:
        return None
    return parts[1], "/".join(parts[2:])


def list_shards(client: Any, location: S3Location) -> list[StoredShard]:
    """Every rig's shard objects under the prefix (``prefix/<rig>/<name>.mcap``), by key."""
    found = []
    prefix = location.prefix + "/" if location.prefix else ""
    paginator = client.get_paginator("list_objects_v2")
    for page in paginator.paginate(Bucket=location.bucket, Prefix=prefix):
        for item in page.get("Contents", []):
            named = rig_shard_key(location, item["Key"])
            if named is not None:
                etag = str(item.get("ETag", "")).strip('"')
                found.append(StoredShard(named[0], item["Key"], int(item["Size"]), etag))
    return sorted(found, key=lambda s: s.key)


def sync_prefix(
    url: str, data_dir: Path, *, client: Any = None, progress: bool = False
) -> list[Path]:
    """Copy (or keep) every rig's shards under ``url`` into ``data_dir``; the local paths."""
    location = S3Location.parse(url)
    client = client or s3_client()
    try:
        shards = list_shards(client, location)
    except Exception as err:  # botocore's errors: unreachable, no bucket, no credentials
        raise DatasetError(f"cannot list {url}: {_short(err)}") from None
    if not shards:
        raise DatasetError(f"no shards under {url} (expected {url.rstrip('/')}/<rig id>/*.mcap)")
    root = data_dir / MIRROR_DIR / location.bucket
    synced_path = root / SYNCED_JSON
    try:
        synced: dict[str, dict[str, Any]] = json.loads(synced_path.read_text())
    except (OSError, ValueError):
        synced = {}
    paths = []
    bar = tqdm(total=sum(s.size for s in shards), unit="B", unit_scale=True, disable=not progress)
    for shard in shards:
        local = mirror_path(data_dir, location.bucket, shard.key)
        known = synced.get(shard.key)
        same = known is not None and known["etag"] == shard.etag and known["bytes"] == shard.size
        if not (same and local.is_file() and local.stat().st_size == shard.size):
            digest = _fetch(client, location.bucket, shard, local, bar)
            synced[shard.key] = {"etag": shard.etag, "bytes": shard.size, "sha256": digest}
            atomic_write_bytes(synced_path, json.dumps(synced, indent=1).encode())
        else:
            bar.update(shard.size)
        paths.append(local)
    bar.close()
    return paths


def _fetch(client: Any, bucket: str, shard: StoredShard, local: Path, bar: tqdm) -> str:
    url = f"s3://{bucket}/{shard.key}"
    try:
        head = client.head_object(Bucket=bucket, Key=shard.key)
        body = client.get_object(Bucket=bucket, Key=shard.key)["Body"]
    except Exception as err:
        raise DatasetError(f"cannot read {url}: {_short(err)}") from None
    local.parent.mkdir(parents=True, exist_ok=True)
    partial = local.with_name(local.name + ".part")
    digest = hashlib.sha256()
    size = 0
    try:
        with partial.open("wb") as out:
            for block in iter(lambda: body.read(CHUNK), b""):
                out.write(block)
                digest.update(block)
                size += len(block)
                bar.update(len(block))
            out.flush()
            os.fsync(out.fileno())
    except Exception as err:
        partial.unlink(missing_ok=True)
        raise DatasetError(f"reading {url} failed: {_short(err)}; run again") from None
    uploaded = head.get("Metadata", {}).get(SHA256_METADATA)
    if size != shard.size or (uploaded is not None and uploaded != digest.hexdigest()):
        partial.unlink()
        raise IntegrityError(
            f"{url} is corrupt: its {size} bytes have sha256 {digest.hexdigest()}, the rig "
            f"uploaded {shard.size} bytes with sha256 {uploaded}; nothing was made of it: "
            "upload the shard again from the rig that holds it"
        )
    os.replace(partial, local)
    fsync_dir(local.parent)
    return digest.hexdigest()


def create_s3_version(
    url: str,
    data_dir: Path,
    *,
    client: Any = None,
    test_rounds: Sequence[int] | None = None,
    test_fraction: float = 0.1,
    seed: int = 0,
    description: str = "",
    progress: bool = False,
) -> tuple[Manifest, bool]:
    """A version of every rig's shards under ``url`` (copied into ``data_dir`` first)."""
    paths = sync_prefix(url, data_dir, client=client, progress=progress)
    return create_version(
        data_dir,
        paths,
        test_rounds=test_rounds,
        test_fraction=test_fraction,
        seed=seed,
        description=description or f"from {url}",
        progress=progress,
    )


def open_object_range(client: Any, bucket: str, key: str, start: int, end: int) -> Iterator[bytes]:
    """The bytes [start, end) of an object, streamed (a server proxying shards it has no copy
    of)."""
    body = client.get_object(Bucket=bucket, Key=key, Range=f"bytes={start}-{end - 1}")["Body"]
    try:
        yield from iter(lambda: body.read(1024 * 1024), b"")
    finally:
        body.close()


def object_size(client: Any, bucket: str, key: str) -> int | None:
    try:
        return int(client.head_object(Bucket=bucket, Key=key)["ContentLength"])
    except Exception:
        return None


def _short(err: Exception) -> str:
    lines = str(err).strip().splitlines()
    return lines[0] if lines else type(err).__name__
