"""Opening what a user names: a data directory, a version (id, folder or manifest) or a URL."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from dataset.errors import VersionNotFoundError
from dataset.manifest import DATASETS_DIR, MANIFEST_NAME, VERSION_ID, Manifest
from dataset.reader import ShardReader, data_dir_shards, open_shards
from dataset.versions import DatasetStore


@dataclass
class Opened:
    reader: ShardReader
    manifest: Manifest | None  # None for a bare data directory (every shard, unfinished too)
    data_dir: Path


def default_cache() -> Path:
    root = os.environ.get("SSVTP_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "ssvtp"
    )
    return Path(root) / "datasets"


def open_source(
    source: str | Path,
    *,
    data_dir: Path | None = None,
    cache: Path | None = None,
    progress: bool = False,
) -> Opened:
    """``source``: an http(s) URL (downloaded into ``cache``, verified), a version id or
    'latest' (in ``data_dir``), a version folder / its manifest.json, or a data directory."""
    text = str(source)
    if text.startswith(("http://", "https://")):
        from dataset.download import download_version  # httpx only when a URL is used

        target = cache or default_cache()
        report = download_version(text, target, progress=progress)
        store = DatasetStore(target)
        manifest = store.load(report.version)
        return Opened(store.reader(manifest), manifest, target)
    if data_dir is not None and (text == "latest" or VERSION_ID.match(text)):
        store = DatasetStore(data_dir)
        manifest = store.resolve(text)
        return Opened(store.reader(manifest), manifest, data_dir)
    path = Path(source)
    if path.name == MANIFEST_NAME:
        path = path.parent
    if (path / MANIFEST_NAME).is_file() and path.parent.name == DATASETS_DIR:
        root = path.parent.parent
        store = DatasetStore(root)
        manifest = store.load(path.name)
        return Opened(store.reader(manifest), manifest, root)
    if path.is_dir():
        shards = data_dir_shards(path)
        if shards:
            return Opened(open_shards(shards), None, path)
        store = DatasetStore(path)
        if store.ids():
            manifest = store.latest()
            return Opened(store.reader(manifest), manifest, path)
    raise VersionNotFoundError(
        f"{source} is not a data directory (with shards/), a dataset version or a URL"
    )
