"""One folder of a split zip on the Hugging Face Hub, without the rest of the archive.

``ssvtp dataset download hf://datasets/OWNER/NAME --subset ssvtp --data DIR``: the public SSVTP
pairs are published inside the TVL dataset as one zip split by ``zip -s`` (``NAME.z01`` ...
``NAME.zip``) beside a much larger unrelated folder. Instead of downloading every part, joining
them and unpacking everything, this

1. asks the Hub for the last part's size and commit (``huggingface_hub``: the ``HF_ENDPOINT``,
   ``HF_TOKEN`` and revision conventions; the commit pins every later request, so the files
   cannot change under a resumed download), and reads the end records and the central
   directory through HTTP Range requests on the files' ``resolve`` URLs;
2. picks the members under the folder named ``--subset`` and fetches exactly their byte ranges
   (one request per run of neighbouring members and part), into sparse local copies of the
   parts that a later run resumes (:mod:`dataset.range_mirror`);
3. decompresses each member with ``zipfile`` (which checks its CRC-32; a member that fails is
   named, its bytes are dropped and nothing is imported), then deletes the copies of the parts;
4. hands the folder to the public-layout import (:func:`dataset.public_layout.import_public`:
   swapped folders, colour order, camera crop), which makes a dataset version.

Everything lives in the Hub's assets cache (``HF_HOME/assets/ssvtp/datasets--OWNER--NAME/
<commit>/``, moved by ``HF_HOME`` or ``HF_ASSETS_CACHE``, or ``--cache``): ``parts/`` while
fetching, then ``files/`` (the extracted folder, kept so that importing again with other options
needs no network).
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import json
import os
import shutil
import time
import zipfile
import zlib
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path, PurePosixPath

import httpx
from pydantic import BaseModel
from tqdm import tqdm  # type: ignore[import-untyped]

from dataset.errors import DownloadError, IntegrityError, LayoutError
from dataset.public_layout import ImportOptions, ImportReport, import_public
from dataset.range_mirror import RemoteFile, covered
from dataset.split_zip import (
    TAIL_BYTES,
    JoinedParts,
    open_split_zip,
    part_names,
    read_end_record,
)
from schemas.files import atomic_write_bytes

DEFAULT_ARCHIVE = "tvl_dataset_sharded.zip"
DEFAULT_SUBSET = "ssvtp"
LIBRARY = "ssvtp"
EXTRACTED_JSON = "extracted.json"
COPY_CHUNK = 1024 * 1024


class HubDownloadReport(BaseModel):
    url: str
    repo_id: str
    revision: str
    commit: str | None
    archive: str
    parts: list[str]
    archive_bytes: int  # all the parts
    subset: str  # the folder inside the archive, e.g. tvl_dataset/ssvtp/
    members: int  # files in it
    member_bytes: int  # uncompressed
    compressed_bytes: int  # the members' compressed data, what a perfect reader must fetch
    fetched_bytes: int  # over the network in this run (central directory included)
    resumed_bytes: int  # already in the cache when this run started
    retries: int  # requests resumed after a dropped connection or a server error
    cache: str
    seconds: float
    imported: ImportReport


@dataclass(frozen=True)
class HubDataset:
    repo_id: str
    revision: str | None
    archive: str | None  # a file named in the URL (hf://datasets/OWNER/NAME/FILE.zip)


def parse_dataset_url(url: str) -> HubDataset:
    """``hf://datasets/OWNER/NAME[@REVISION][/ARCHIVE]`` (the Hub's own URI syntax)."""
    from huggingface_hub import parse_hf_uri
    from huggingface_hub.errors import HfUriError

    try:
        uri = parse_hf_uri(url)
    except HfUriError as err:
        raise DownloadError(f"{url!r} is not a Hub URL ({err})") from None
    if uri.type != "dataset":
        raise DownloadError(
            f"{url!r} names a {uri.type} repository; the SSVTP pairs are in a dataset "
            "repository: hf://datasets/OWNER/NAME"
        )
    return HubDataset(uri.id, uri.revision, uri.path_in_repo or None)


def _library_version() -> str:
    try:
        return version("ssvtp")
    except PackageNotFoundError:
        return "0.0.0+unknown"


class HubFiles:
    """The files of one dataset repository at one revision, as :class:`RemoteFile` objects."""

    def __init__(
        self,
        client: httpx.Client,
        repo_id: str,
        revision: str,
        endpoint: str,
        token: str | bool | None,
        *,
        retries: int,
        on_bytes: Callable[[int], None] | None = None,
    ) -> None:
        self.client, self.repo_id, self.revision = client, repo_id, revision
        self.endpoint, self.token, self.retries, self.on_bytes = endpoint, token, retries, on_bytes
        self.commit: str | None = None

    def url(self, filename: str) -> str:
        from huggingface_hub import hf_hub_url

        revision = self.commit or self.revision
        return hf_hub_url(
            self.repo_id, filename, repo_type="dataset", revision=revision, endpoint=self.endpoint
        )

    def metadata(self, filename: str) -> tuple[int, str]:
        """(size, ETag) of ``filename``; the first call pins the revision to its commit."""
        from huggingface_hub import get_hf_file_metadata
        from huggingface_hub.errors import (
            EntryNotFoundError,
            GatedRepoError,
            HfHubHTTPError,
            RepositoryNotFoundError,
            RevisionNotFoundError,
        )

        url = self.url(filename)
        where = f"{self.repo_id}@{self.commit or self.revision}"
        try:
            meta = get_hf_file_metadata(
                url,
                token=self.token,
                endpoint=self.endpoint,
                library_name=LIBRARY,
                library_version=_library_version(),
                retry_on_errors=True,
            )
        except GatedRepoError:
            raise DownloadError(
                f"{where} is gated: accept its conditions on the Hub, then set HF_TOKEN (or "
                "log in with `hf auth login`)"
            ) from None
        except RepositoryNotFoundError:
            raise DownloadError(
                f"no dataset repository {self.repo_id} at {self.endpoint} (or it is private: "
                "set HF_TOKEN)"
            ) from None
        except RevisionNotFoundError:
            raise DownloadError(f"{self.repo_id} has no revision {self.revision!r}") from None
        except EntryNotFoundError:
            raise DownloadError(
                f"{where} has no file {filename!r}; name the archive with --archive (and its "
                "parts with --parts) if it is called otherwise"
            ) from None
        except HfHubHTTPError as err:
            raise DownloadError(f"{url}: {str(err).splitlines()[0]}") from None
        except Exception as err:
            # a transport error, raised by the Hub client's own HTTP library: say what it said
            first = str(err).splitlines()[0] if str(err) else type(err).__name__
            raise DownloadError(f"cannot reach {url}: {first}") from None
        if meta.size is None:
            raise DownloadError(f"{url}: the Hub did not say how large the file is")
        if self.commit is None and meta.commit_hash:
            self.commit = meta.commit_hash
        return meta.size, meta.etag or ""

    def open(self, filename: str, mirror: Path) -> RemoteFile:
        size, etag = self.metadata(filename)
        return RemoteFile(
            self.client,
            self.url(filename),
            size,
            mirror,
            identity=etag,
            name=filename,
            retries=self.retries,
            on_bytes=self.on_bytes,
        )


def subset_prefix(names: Sequence[str], subset: str) -> str:
    """The archive folder ``subset`` names: a folder name anywhere (``ssvtp`` ->
    ``tvl_dataset/ssvtp/``) or a path from the archive's root."""
    subset = subset.strip("/")
    if not subset:
        raise LayoutError("--subset names a folder of the archive, e.g. ssvtp")
    found: set[str] = set()
    for name in names:
        if "/" in subset:
            if name.startswith(subset + "/"):
                found.add(subset + "/")
            continue
        parts = name.split("/")
        for k, part in enumerate(parts[:-1]):
            if part == subset:
                found.add("/".join(parts[: k + 1]) + "/")
    if not found:
        tops = sorted({"/".join(n.split("/")[:2]) for n in names if "/" in n})[:10]
        raise LayoutError(f"the archive has no folder {subset!r}; its folders include {tops}")
    if len(found) > 1:
        raise LayoutError(
            f"several folders of the archive are named {subset!r}: {sorted(found)}; pass "
            "--subset with the whole path"
        )
    return found.pop()


def _safe_member(name: str) -> None:
    path = PurePosixPath(name)
    if path.is_absolute() or ".." in path.parts or "\\" in name or "\x00" in name:
        raise LayoutError(f"archive member {name!r} would land outside the folder; refused")


def member_extents(archive: zipfile.ZipFile) -> dict[str, tuple[int, int]]:
    """Each member's bytes in the joined archive: its local header up to the next record (so
    a data descriptor after the data is included)."""
    infos = sorted(archive.infolist(), key=lambda i: i.header_offset)
    ends = [i.header_offset for i in infos[1:]] + [archive.start_dir]
    return {info.filename: (info.header_offset, end) for info, end in zip(infos, ends, strict=True)}


def runs(extents: Sequence[tuple[int, int]]) -> list[tuple[int, int]]:
    """Neighbouring extents merged: one request each (and per part it crosses)."""
    merged: list[tuple[int, int]] = []
    for start, end in sorted(extents):
        if merged and start <= merged[-1][1]:
            merged[-1] = (merged[-1][0], max(end, merged[-1][1]))
        else:
            merged.append((start, end))
    return merged


@contextlib.contextmanager
def _exclusive(folder: Path) -> Iterator[None]:
    folder.mkdir(parents=True, exist_ok=True)
    with (folder / ".lock").open("w") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise DownloadError(f"another download into {folder} is running") from None
        yield


def default_cache(repo_id: str, revision: str) -> Path:
    from huggingface_hub import cached_assets_path

    return cached_assets_path(LIBRARY, namespace=f"datasets--{repo_id}", subfolder=revision)


def _client(token: str | bool | None) -> httpx.Client:
    from huggingface_hub.utils import build_hf_headers  # type: ignore[attr-defined]  # lazy export

    headers = build_hf_headers(
        token=token, library_name=LIBRARY, library_version=_library_version()
    )
    # httpx drops Authorization when a redirect leaves the Hub's host (the CDN needs none)
    return httpx.Client(
        headers=headers, follow_redirects=True, timeout=httpx.Timeout(60.0, connect=15.0)
    )


@dataclass
class _Extracted:
    prefix: str
    members: int
    member_bytes: int
    compressed_bytes: int
    archive_bytes: int
    parts: list[str]


def download_subset(
    url: str,
    data_dir: Path,
    *,
    subset: str = DEFAULT_SUBSET,
    revision: str | None = None,
    archive: str | None = None,
    parts: Sequence[str] | None = None,
    cache: Path | None = None,
    endpoint: str | None = None,
    token: str | bool | None = None,
    import_options: ImportOptions | None = None,
    retries: int = 5,
    progress: bool = False,
) -> HubDownloadReport:
    """Fetch the ``subset`` folder of the split archive in a Hub dataset and import it."""
    from huggingface_hub import constants

    started = time.monotonic()
    dataset = parse_dataset_url(url)
    if revision and dataset.revision and revision != dataset.revision:
        raise DownloadError(f"{url} names revision {dataset.revision}, --revision {revision}")
    revision = revision or dataset.revision or constants.DEFAULT_REVISION
    archive_name = archive or dataset.archive or DEFAULT_ARCHIVE
    endpoint = (endpoint or constants.ENDPOINT).rstrip("/")
    bar = tqdm(desc="fetching", unit="B", unit_scale=True, disable=not progress)
    with _client(token) as client:
        hub = HubFiles(
            client, dataset.repo_id, revision, endpoint, token, retries=retries, on_bytes=bar.update
        )
        hub.metadata(archive_name)  # pins the commit (and fails early on a wrong name)
        work = cache or default_cache(dataset.repo_id, hub.commit or revision)
        with _exclusive(work):
            done = _read_extracted(work, subset)
            fetched = resumed = retried = 0
            if done is None:
                done, fetched, resumed, retried = _fetch_and_extract(
                    hub, work, archive_name, parts, subset, bar
                )
            bar.close()
    name = (import_options.name if import_options else None) or (
        f"{dataset.repo_id.split('/')[-1]}-{subset.strip('/').replace('/', '-')}"
    )
    options = dataclasses.replace(import_options or ImportOptions(), name=name)
    imported = import_public(work / "files" / done.prefix, data_dir, options, progress=progress)
    return HubDownloadReport(
        url=url,
        repo_id=dataset.repo_id,
        revision=revision,
        commit=hub.commit,
        archive=archive_name,
        parts=done.parts,
        archive_bytes=done.archive_bytes,
        subset=done.prefix,
        members=done.members,
        member_bytes=done.member_bytes,
        compressed_bytes=done.compressed_bytes,
        fetched_bytes=fetched,
        resumed_bytes=resumed,
        retries=retried,
        cache=str(work),
        seconds=round(time.monotonic() - started, 3),
        imported=imported,
    )


def _read_extracted(work: Path, subset: str) -> _Extracted | None:
    try:
        saved = json.loads((work / EXTRACTED_JSON).read_text())
    except (OSError, ValueError):
        return None
    if saved.get("subset") != subset or not (work / "files" / saved["prefix"]).is_dir():
        return None
    return _Extracted(
        saved["prefix"],
        saved["members"],
        saved["member_bytes"],
        saved["compressed_bytes"],
        saved["archive_bytes"],
        saved["parts"],
    )


def _fetch_and_extract(
    hub: HubFiles,
    work: Path,
    archive_name: str,
    part_list: Sequence[str] | None,
    subset: str,
    bar: tqdm,
) -> tuple[_Extracted, int, int, int]:
    mirrors = work / "parts"
    last = hub.open(archive_name, mirrors / PurePosixPath(archive_name).name)
    files = [last]
    try:
        last.ensure(max(0, last.size - TAIL_BYTES), last.size)
        end = read_end_record(last)
        names = list(part_list) if part_list else part_names(archive_name, end.disks)
        if len(names) != end.disks or names[-1] != archive_name:
            raise DownloadError(
                f"{archive_name} is the last of {end.disks} parts; --parts named {len(names)} "
                f"ending with {names[-1]!r}"
            )
        files = [hub.open(n, mirrors / PurePosixPath(n).name) for n in names[:-1]] + [last]
        try:
            archive = open_split_zip(files, end)
        except (zipfile.BadZipFile, OSError) as err:
            raise IntegrityError(f"{archive_name}: not a readable zip archive ({err})") from None
        joined = archive.fp
        assert isinstance(joined, JoinedParts)
        prefix = subset_prefix(archive.namelist(), subset)
        wanted = [i for i in archive.infolist() if i.filename.startswith(prefix)]
        for info in wanted:
            _safe_member(info.filename)
        extents = member_extents(archive)
        spans = runs([extents[i.filename] for i in wanted])
        resumed = sum(f.had_at_start for f in files)
        bar.reset(total=sum(e - s for s, e in spans))
        bar.update(sum(_held(joined, files, s, e) for s, e in spans))
        for start, stop in spans:
            for disk, local, take in joined.pieces(start, stop):
                files[disk].ensure(local, local + take)
        bad = _extract(archive, wanted, work / "files", files, joined, extents)
        if bad:
            first, why = bad[0]
            raise IntegrityError(
                f"{len(bad)} archive members failed their check, first {first}: {why}; their "
                "bytes were dropped from the cache, run the same command again to fetch them "
                "again (if they fail again, the archive itself is damaged)"
            )
        done = _Extracted(
            prefix=prefix,
            members=sum(not i.is_dir() for i in wanted),
            member_bytes=sum(i.file_size for i in wanted),
            compressed_bytes=sum(i.compress_size for i in wanted),
            archive_bytes=joined.size,
            parts=names,
        )
        fetched = sum(f.fetched_bytes for f in files)
        retried = sum(f.retried for f in files)
        os.sync()  # the extracted files are on disk before the cache says they are complete
        atomic_write_bytes(
            work / EXTRACTED_JSON, json.dumps({"subset": subset, **vars(done)}).encode()
        )
        for f in files:
            f.remove()
        return done, fetched, resumed, retried
    finally:
        for f in files:
            f.close()


def _held(joined: JoinedParts, files: Sequence[RemoteFile], start: int, stop: int) -> int:
    held = 0
    for disk, local, take in joined.pieces(start, stop):
        clipped = [(max(lo, local), min(hi, local + take)) for lo, hi in files[disk].have]
        held += covered([(lo, hi) for lo, hi in clipped if lo < hi])
    return held


def _extract(
    archive: zipfile.ZipFile,
    wanted: Sequence[zipfile.ZipInfo],
    root: Path,
    files: Sequence[RemoteFile],
    joined: JoinedParts,
    extents: dict[str, tuple[int, int]],
) -> list[tuple[str, str]]:
    """Write each member under ``root`` (CRC-checked by zipfile); the members that failed."""
    bad: list[tuple[str, str]] = []
    for info in sorted(wanted, key=lambda i: i.header_offset):
        target = root / info.filename
        if info.is_dir():
            target.mkdir(parents=True, exist_ok=True)
            continue
        if target.is_file() and target.stat().st_size == info.file_size:
            continue  # written by an earlier run, after its CRC passed
        target.parent.mkdir(parents=True, exist_ok=True)
        partial = target.with_name(target.name + ".partial")
        try:
            with archive.open(info) as source, partial.open("wb") as out:
                shutil.copyfileobj(source, out, COPY_CHUNK)
            os.replace(partial, target)
        except (zipfile.BadZipFile, zlib.error, EOFError, NotImplementedError, RuntimeError) as err:
            partial.unlink(missing_ok=True)
            bad.append((info.filename, str(err) or type(err).__name__))
            start, stop = extents[info.filename]
            for disk, local, take in joined.pieces(start, stop):
                files[disk].forget(local, local + take)
    return bad
