"""The download client: fetch a version into a data directory, resuming, verifying every byte.

``download_version("http://host:8765/api/v1/datasets/<id>", DIR)`` (or ``.../datasets/latest``,
or just ``http://host:8765`` for the newest version) writes ``DIR/datasets/<id>/manifest.json``
and every shard at its manifest path, so DIR is then a data directory like the server's.

- The manifest is checked against its id (the id is a hash of the content) before anything else.
- Each shard goes to ``<path>.part``; a later run (or a retry after a dropped connection) asks
  for the rest with ``Range`` + ``If-Range: <sha256 ETag>``; a 200 instead of a 206 (the file
  changed) starts over.
- The sha256 of the whole file (the part already on disk included) must match the manifest, or
  the part is deleted and the download fails: a flipped byte is never kept.
- A shard already present with the right size and sha256 is not fetched again.
"""

from __future__ import annotations

import hashlib
import os
import re
import time
from collections.abc import Callable
from pathlib import Path
from urllib.parse import urlsplit

import httpx
from pydantic import BaseModel
from tqdm import tqdm  # type: ignore[import-untyped]

from dataset.errors import DownloadError, IntegrityError
from dataset.manifest import (
    DATASETS_DIR,
    MANIFEST_NAME,
    Manifest,
    ShardEntry,
    manifest_bytes,
    parse_manifest,
    sha256_file,
)
from schemas.files import atomic_write_bytes

API_PREFIX = "/api/v1"
READ_SIZE = 1024 * 1024
_VERSION_URL = re.compile(r"^(?P<base>.*?)/api/v1/datasets(?:/(?P<version>[^/]+))?/?$")


class ShardResult(BaseModel):
    path: str
    bytes: int
    fetched_bytes: int  # over the network in this run
    resumed_from: int  # bytes already on disk when this run started on it
    skipped: bool  # already complete and verified
    attempts: int


class DownloadReport(BaseModel):
    version: str
    url: str
    data_dir: str
    samples: int
    bytes: int
    fetched_bytes: int
    seconds: float
    shards: list[ShardResult]


def split_url(url: str) -> tuple[str, str]:
    """(server base URL, version or 'latest')."""
    parts = urlsplit(url)
    if parts.scheme not in ("http", "https") or not parts.netloc:
        raise DownloadError(f"{url!r} is not an http(s) URL")
    trimmed = url.rstrip("/")
    match = _VERSION_URL.match(trimmed)
    if match:
        return match.group("base"), match.group("version") or "latest"
    if parts.path in ("", "/"):
        return trimmed, "latest"
    raise DownloadError(
        f"{url!r} is neither a server (http://host:port) nor a version "
        "(http://host:port/api/v1/datasets/<id>)"
    )


def fetch_manifest(client: httpx.Client, base: str, version: str) -> Manifest:
    url = f"{base}{API_PREFIX}/datasets/{version}"
    try:
        response = client.get(url)
    except httpx.HTTPError as err:
        raise DownloadError(f"cannot reach {url}: {err}") from err
    if response.status_code == 404:
        raise DownloadError(f"{url}: no such dataset version on the server")
    if response.status_code != 200:
        raise DownloadError(f"{url}: HTTP {response.status_code} {response.text[:200]}")
    manifest = parse_manifest(response.content, url)
    if version not in ("latest", manifest.id):
        raise IntegrityError(f"{url} answered with version {manifest.id}, not {version}")
    return manifest


def _hash_prefix(path: Path) -> tuple[hashlib._Hash, int]:
    digest = hashlib.sha256()
    size = 0
    with path.open("rb") as f:
        while piece := f.read(READ_SIZE):
            digest.update(piece)
            size += len(piece)
    return digest, size


def download_shard(
    client: httpx.Client,
    base: str,
    manifest: Manifest,
    entry: ShardEntry,
    data_dir: Path,
    *,
    retries: int = 3,
    on_bytes: Callable[[int], None] | None = None,
) -> ShardResult:
    final = data_dir / entry.path
    # never outside DIR, whatever a (checked, but remote) manifest says
    if not final.resolve().is_relative_to(data_dir.resolve()):
        raise IntegrityError(f"manifest path {entry.path!r} escapes {data_dir}")
    complete = final.is_file() and final.stat().st_size == entry.bytes
    if complete and sha256_file(final) == entry.sha256:
        return ShardResult(
            path=entry.path,
            bytes=entry.bytes,
            fetched_bytes=0,
            resumed_from=entry.bytes,
            skipped=True,
            attempts=0,
        )
    final.parent.mkdir(parents=True, exist_ok=True)
    part = final.with_name(final.name + ".part")
    url = f"{base}{API_PREFIX}/datasets/{manifest.id}/files/{entry.path}"
    resumed_from = part.stat().st_size if part.is_file() else 0
    fetched = 0
    attempts = 0
    while True:
        attempts += 1
        have = part.stat().st_size if part.is_file() else 0
        if have > entry.bytes:
            part.unlink()
            have = 0
        digest, have = _hash_prefix(part) if have else (hashlib.sha256(), 0)
        headers = {"If-Range": entry.etag, "Range": f"bytes={have}-"} if have else {}
        try:
            if have < entry.bytes:
                with client.stream("GET", url, headers=headers) as response:
                    if response.status_code == 404:
                        raise DownloadError(f"{url}: not on the server (404)")
                    if response.status_code == 200:
                        mode, digest, have = "wb", hashlib.sha256(), 0  # whole file: start over
                    elif response.status_code == 206:
                        mode = "ab"
                    elif response.status_code == 416:
                        part.unlink(missing_ok=True)
                        raise httpx.TransportError("416 on resume; starting over")
                    else:
                        raise DownloadError(f"{url}: HTTP {response.status_code}")
                    with part.open(mode) as out:
                        for piece in response.iter_bytes(READ_SIZE):
                            out.write(piece)
                            digest.update(piece)
                            have += len(piece)
                            fetched += len(piece)
                            if on_bytes is not None:
                                on_bytes(len(piece))
                        out.flush()
                        os.fsync(out.fileno())
        except (httpx.TransportError, httpx.RemoteProtocolError) as err:
            if attempts > retries:
                raise DownloadError(
                    f"{url}: failed after {attempts} attempts ({err}); run the download again "
                    "to resume"
                ) from err
            time.sleep(min(2.0, 0.2 * attempts))
            continue
        if have < entry.bytes:
            if attempts > retries:
                raise DownloadError(f"{url}: connection kept ending early; run again to resume")
            continue
        if have != entry.bytes or digest.hexdigest() != entry.sha256:
            part.unlink(missing_ok=True)
            raise IntegrityError(
                f"{entry.path}: downloaded {have} bytes with sha256 {digest.hexdigest()}, the "
                f"manifest says {entry.bytes} bytes, {entry.sha256}; the partial file was "
                "deleted"
            )
        os.replace(part, final)
        return ShardResult(
            path=entry.path,
            bytes=entry.bytes,
            fetched_bytes=fetched,
            resumed_from=resumed_from,
            skipped=False,
            attempts=attempts,
        )


def download_version(
    url: str,
    data_dir: Path,
    *,
    progress: bool = False,
    retries: int = 3,
    timeout_s: float = 30.0,
) -> DownloadReport:
    base, version = split_url(url)
    started = time.monotonic()
    with httpx.Client(timeout=timeout_s, follow_redirects=True) as client:
        manifest = fetch_manifest(client, base, version)
        bar = tqdm(
            total=manifest.total_bytes,
            desc=f"dataset {manifest.id}",
            unit="B",
            unit_scale=True,
            disable=not progress,
        )
        results = []
        for entry in manifest.shards:
            result = download_shard(
                client, base, manifest, entry, data_dir, retries=retries, on_bytes=bar.update
            )
            if result.skipped or result.resumed_from:
                bar.update(result.resumed_from if not result.skipped else entry.bytes)
            results.append(result)
        bar.close()
    atomic_write_bytes(
        data_dir / DATASETS_DIR / manifest.id / MANIFEST_NAME, manifest_bytes(manifest)
    )
    return DownloadReport(
        version=manifest.id,
        url=f"{base}{API_PREFIX}/datasets/{manifest.id}",
        data_dir=str(data_dir),
        samples=manifest.samples,
        bytes=manifest.total_bytes,
        fetched_bytes=sum(r.fetched_bytes for r in results),
        seconds=round(time.monotonic() - started, 3),
        shards=results,
    )
