"""The checkpoint registry: versioned directories, atomic publish, ``latest``, verified fetch.

Layout of a registry directory::

    REGISTRY/
      v0001/                  one immutable version
        manifest.json         schemas.training.CheckpointManifest
        vision.safetensors    one file per network
        tactile.safetensors
        rotation.safetensors
      v0002/ ...
      latest                  "v0002\\n", replaced with os.replace (a file, not a symlink, so it
                              means the same over HTTP and on any filesystem)
      .uploads/<id>/          staging: a version is built here, then renamed into place
      .lock                   flock'ed while a version number is taken

Publishing (local, or through the HTTP routes for a trainer on another machine) is: begin an
upload with a draft manifest that lists every file's sha256 and size, write the files (each is
hashed as it arrives and refused on a mismatch or if it is not safetensors), commit. The commit
takes the lock, picks the next number, writes ``manifest.json`` into the staging directory,
renames it to ``vNNNN`` (atomic: a reader sees the whole version or none) and then replaces
``latest``. The version is built in a fresh directory from exactly the manifest's files (hard
links to what was verified), so nothing a racing upload leaves behind gets published, and only
after every file's header matches the networks its model spec builds
(:mod:`training.checkpoint_spec`). A draft carries its training run's id: committing a run that
is already published returns that version instead of making a second one (a trainer killed
after publishing and restarted publishes nothing new).

Every file served or fetched from a registry directory is the regular file ``vNNNN/NAME`` itself
(no symlink inside the registry is followed) with the size its manifest lists.

Fetching (:func:`fetch`, from a directory or an ``http(s)://`` URL) copies a version into a
local cache, verifying every file's size and sha256 against the manifest while it streams; any
mismatch is refused with :class:`ChecksumMismatchError` and nothing is left in the cache.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import re
import secrets
import shutil
import time
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, BinaryIO, Protocol

import torch
from pydantic import ValidationError

from schemas.config import describe_validation_error
from schemas.errors import SsvtpError
from schemas.files import atomic_write_bytes, fsync_dir
from schemas.training import (
    FILE_NAME_PATTERN,
    VERSION_PATTERN,
    CheckpointDraft,
    CheckpointManifest,
    FileEntry,
    RegistryListing,
    VersionSummary,
)
from training.checkpoint_io import (
    CHUNK,
    check_safetensors_header,
    save_tensors,
    sha256_file,
)
from training.checkpoint_spec import check_network_files, check_networks

MANIFEST = "manifest.json"
LATEST = "latest"
UPLOADS = ".uploads"
API_PATH = "/api/v1/checkpoints"
STALE_UPLOAD_S = 24 * 3600
HTTP_TIMEOUT_S = 30.0


class RegistryError(SsvtpError):
    """The registry cannot do what was asked; the message says why."""


class VersionNotFoundError(RegistryError):
    pass


class ChecksumMismatchError(RegistryError):
    """A file's size or sha256 differs from its manifest: refused."""


class UploadError(RegistryError):
    """An upload is unknown, incomplete or does not match its draft."""


def valid_file_name(name: str) -> bool:
    return re.fullmatch(FILE_NAME_PATTERN, name) is not None


def valid_version(version: str) -> bool:
    return re.fullmatch(VERSION_PATTERN, version) is not None


def _check_names(draft: CheckpointDraft) -> None:
    bad = [n for n in draft.files if not valid_file_name(n)]
    if bad:
        raise UploadError(f"file name {bad[0]!r} is not allowed (want NAME.safetensors)")
    unknown = [f for f in draft.networks.values() if f not in draft.files]
    if unknown:
        raise UploadError(f"network file {unknown[0]!r} is not among the manifest's files")


def parse_manifest(raw: bytes | str, where: str) -> CheckpointManifest:
    try:
        manifest = CheckpointManifest.model_validate_json(raw)
    except ValidationError as err:
        raise RegistryError(describe_validation_error(err, f"manifest {where}")) from None
    _check_names(manifest)
    return manifest


def copy_verified(
    source: BinaryIO, destination: Path, expected: FileEntry, name: str, where: str
) -> None:
    """Stream ``source`` to ``destination`` (fsynced), refusing a size or sha256 mismatch.

    Never reads more than the expected size plus one byte, so a huge body costs nothing.
    """
    digest = hashlib.sha256()
    size = 0
    try:
        with destination.open("wb") as out:
            while chunk := source.read(min(CHUNK, expected.size + 1 - size) or 1):
                size += len(chunk)
                if size > expected.size:
                    break
                digest.update(chunk)
                out.write(chunk)
            out.flush()
            os.fsync(out.fileno())
        if size != expected.size:
            more = "more than" if size > expected.size else f"{size} bytes, not"
            raise ChecksumMismatchError(
                f"{name} from {where}: size mismatch ({more} the {expected.size} bytes the "
                "manifest lists); refused"
            )
        if digest.hexdigest() != expected.sha256:
            raise ChecksumMismatchError(
                f"{name} from {where}: sha256 mismatch (manifest {expected.sha256[:16]}..., "
                f"file {digest.hexdigest()[:16]}...); the file was altered or corrupted; refused"
            )
        check_safetensors_header(destination, label=f"{name} from {where}")
    except BaseException:
        destination.unlink(missing_ok=True)
        raise


# --- a registry directory --------------------------------------------------------------------


class Registry:
    """A registry directory: read its versions, publish new ones."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)

    # reading

    def versions(self) -> list[str]:
        if not self.root.is_dir():
            return []
        found = [
            p.name
            for p in self.root.iterdir()
            if valid_version(p.name) and (p / MANIFEST).is_file()
        ]
        return sorted(found, key=lambda v: int(v[1:]))

    def latest(self) -> str | None:
        try:
            version = (self.root / LATEST).read_text().strip()
        except FileNotFoundError:
            return None
        return version if valid_version(version) else None

    def resolve(self, version: str) -> str:
        resolved = self.latest() if version == LATEST else version
        if resolved is None:
            raise VersionNotFoundError(f"the registry {self.root} has no published version yet")
        if not valid_version(resolved) or not (self.root / resolved / MANIFEST).is_file():
            raise VersionNotFoundError(f"the registry {self.root} has no version {version!r}")
        return resolved

    def manifest_bytes(self, version: str) -> bytes:
        resolved = self.resolve(version)
        return confined_file(self.root, resolved, MANIFEST).read_bytes()

    def manifest(self, version: str) -> CheckpointManifest:
        resolved = self.resolve(version)
        return parse_manifest(self.manifest_bytes(resolved), f"{self.root}/{resolved}")

    def file_path(self, version: str, name: str) -> Path:
        """The file ``name`` of ``version``: inside the registry, its manifest's size."""
        manifest = self.manifest(version)
        entry = manifest.files.get(name)
        if entry is None:
            raise VersionNotFoundError(f"version {manifest.version} has no file {name!r}")
        return confined_file(self.root, manifest.version, name, entry.size)

    def listing(self) -> RegistryListing:
        summaries = [summarize(self.manifest(v)) for v in self.versions()]
        return RegistryListing(latest=self.latest(), versions=summaries)

    # publishing

    def begin(self, draft: CheckpointDraft) -> str:
        """Open an upload for ``draft``; returns its id. Its files go in :meth:`upload_dir`."""
        _check_names(draft)
        check_networks(draft, "the draft")
        uploads = self.root / UPLOADS
        uploads.mkdir(parents=True, exist_ok=True)
        self._drop_stale_uploads(uploads)
        upload_id = secrets.token_hex(8)
        directory = uploads / upload_id
        directory.mkdir()
        atomic_write_bytes(directory / ".draft.json", draft.model_dump_json(indent=2).encode())
        return upload_id

    def upload_dir(self, upload_id: str) -> Path:
        if not re.fullmatch(r"[0-9a-f]{16}", upload_id):
            raise UploadError(f"unknown upload {upload_id!r}")
        directory = self.root / UPLOADS / upload_id
        if not (directory / ".draft.json").is_file():
            raise UploadError(f"unknown upload {upload_id!r} (expired or committed)")
        return directory

    def draft(self, upload_id: str) -> CheckpointDraft:
        raw = (self.upload_dir(upload_id) / ".draft.json").read_bytes()
        return CheckpointDraft.model_validate_json(raw)

    def receive(self, upload_id: str, name: str, stream: BinaryIO) -> FileEntry:
        """Store one file of an upload from ``stream``, verified against the draft."""
        draft = self.draft(upload_id)
        if name not in draft.files:
            raise UploadError(f"{name!r} is not among the draft's files")
        directory = self.upload_dir(upload_id)
        part = directory / f".{name}.{secrets.token_hex(4)}.part"  # concurrent PUTs never mix
        try:
            copy_verified(stream, part, draft.files[name], name, "the upload")
            os.replace(part, directory / name)
        except (OSError, SsvtpError):
            if not (directory / ".draft.json").is_file():  # committed or expired meanwhile
                raise UploadError(
                    f"upload {upload_id} was committed or expired while {name} arrived"
                ) from None
            raise
        return draft.files[name]

    def commit(self, upload_id: str) -> CheckpointManifest:
        """Publish a complete upload as the next version and point ``latest`` at it."""
        draft = self.draft(upload_id)
        directory = self.upload_dir(upload_id)
        label = f"upload {upload_id}"
        check_networks(draft, label)
        with self._locked():
            existing = self._version_of_run(draft.run_id)
            if existing is not None:
                shutil.rmtree(directory, ignore_errors=True)
                return existing
            staging = self.root / UPLOADS / f".commit-{secrets.token_hex(8)}"
            staging.mkdir()
            try:
                for name, entry in draft.files.items():
                    if not (directory / name).is_file():
                        raise UploadError(f"{label} lacks {name}; upload it before committing")
                    # this very file, whatever a PUT still running does to the upload later
                    _link_or_copy(directory / name, staging / name)
                    if sha256_file(staging / name) != (entry.sha256, entry.size):
                        raise ChecksumMismatchError(f"{name} in {label} does not match its draft")
                check_network_files(staging, draft, label)
                numbers = [int(v[1:]) for v in self.versions()]
                version = f"v{(max(numbers) + 1) if numbers else 1:04d}"
                manifest = CheckpointManifest(
                    **draft.model_dump(),
                    version=version,
                    created=datetime.now(UTC).isoformat(timespec="seconds"),
                )
                atomic_write_bytes(staging / MANIFEST, manifest.model_dump_json(indent=2).encode())
                os.rename(staging, self.root / version)
            except BaseException:
                shutil.rmtree(staging, ignore_errors=True)
                raise
            fsync_dir(self.root)
            atomic_write_bytes(self.root / LATEST, f"{version}\n".encode())
        shutil.rmtree(directory, ignore_errors=True)
        return manifest

    def publish(
        self, networks: Mapping[str, Mapping[str, torch.Tensor]], draft_fields: DraftFields
    ) -> CheckpointManifest:
        """Write ``networks`` (name -> state dict) and publish them as the next version."""
        upload_id: str | None = None
        staging = self.root / UPLOADS / f".local-{secrets.token_hex(8)}"
        staging.mkdir(parents=True)
        try:
            draft = write_networks(staging, networks, draft_fields)
            upload_id = self.begin(draft)
            for name in draft.files:
                os.replace(staging / name, self.upload_dir(upload_id) / name)
            return self.commit(upload_id)
        finally:
            shutil.rmtree(staging, ignore_errors=True)
            if upload_id is not None:
                shutil.rmtree(self.root / UPLOADS / upload_id, ignore_errors=True)

    def _version_of_run(self, run_id: str) -> CheckpointManifest | None:
        for version in reversed(self.versions()):
            manifest = self.manifest(version)
            if manifest.run_id == run_id:
                return manifest
        return None

    @contextlib.contextmanager
    def _locked(self) -> Iterator[None]:
        self.root.mkdir(parents=True, exist_ok=True)
        with (self.root / ".lock").open("a") as handle:
            fcntl.flock(handle, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(handle, fcntl.LOCK_UN)

    @staticmethod
    def _drop_stale_uploads(uploads: Path) -> None:
        now = time.time()
        for entry in uploads.iterdir():
            with contextlib.suppress(OSError):
                if now - entry.stat().st_mtime > STALE_UPLOAD_S:
                    shutil.rmtree(entry, ignore_errors=True)


def confined_file(root: Path, version: str, name: str, size: int | None = None) -> Path:
    """``root/version/name`` if it is a regular file reached without leaving through a
    symlink (and, given ``size``, of that size); raises :class:`ChecksumMismatchError`."""
    expected = root.resolve() / version / name
    found = (root / version / name).resolve()
    if found != expected or not found.is_file():
        raise ChecksumMismatchError(
            f"version {version}: {name} is not a regular file inside the registry (a symlink "
            "or a special file); refused"
        )
    actual = found.stat().st_size
    if size is not None and actual != size:
        raise ChecksumMismatchError(
            f"version {version}: {name}: size mismatch ({actual} bytes, manifest {size}); refused"
        )
    return found


def _link_or_copy(source: Path, target: Path) -> None:
    try:
        os.link(source, target)
    except OSError:  # a file system without hard links
        shutil.copyfile(source, target)


def summarize(manifest: CheckpointManifest) -> VersionSummary:
    return VersionSummary(
        version=manifest.version,
        created=manifest.created,
        parent_version=manifest.parent_version,
        dataset_version=manifest.dataset.version,
        backbone=manifest.model.backbone,
        metrics=manifest.metrics,
        bytes=sum(f.size for f in manifest.files.values()),
    )


@dataclass(frozen=True)
class DraftFields:
    """Everything of a draft manifest except the files, which :func:`write_networks` adds."""

    run_id: str
    model: Mapping[str, Any]
    parent_version: str | None = None
    dataset: Mapping[str, Any] | None = None
    training_config: Mapping[str, Any] | None = None
    metrics: Mapping[str, float] | None = None
    code_version: str = "unknown"
    initialisation: Mapping[str, Any] | None = None  # network -> schemas.training.Initialisation


def write_networks(
    directory: Path, networks: Mapping[str, Mapping[str, torch.Tensor]], fields: DraftFields
) -> CheckpointDraft:
    """Save each network as ``<name>.safetensors`` in ``directory``; the draft listing them."""
    files: dict[str, FileEntry] = {}
    names: dict[str, str] = {}
    for network, state in networks.items():
        file_name = f"{network}.safetensors"
        save_tensors(directory / file_name, state, {"network": network, "run_id": fields.run_id})
        digest, size = sha256_file(directory / file_name)
        files[file_name] = FileEntry(sha256=digest, size=size)
        names[network] = file_name
    try:
        return CheckpointDraft(
            run_id=fields.run_id,
            parent_version=fields.parent_version,
            dataset=dict(fields.dataset or {}),
            model=dict(fields.model),
            training_config=dict(fields.training_config or {}),
            metrics=dict(fields.metrics or {}),
            code_version=fields.code_version,
            initialisation=dict(fields.initialisation or {}),
            networks=names,
            files=files,
        )
    except ValidationError as err:
        raise RegistryError(describe_validation_error(err, "checkpoint draft")) from None


# --- sources: a directory or an HTTP server ---------------------------------------------------


class Source(Protocol):
    description: str

    def listing(self) -> RegistryListing: ...

    def manifest(self, version: str) -> CheckpointManifest: ...

    def open_file(self, version: str, name: str) -> contextlib.AbstractContextManager[BinaryIO]: ...


class DirectorySource:
    def __init__(self, root: Path) -> None:
        if not root.is_dir():
            raise RegistryError(f"the registry directory {root} does not exist")
        self.registry = Registry(root)
        self.description = str(root.resolve())

    def listing(self) -> RegistryListing:
        return self.registry.listing()

    def manifest(self, version: str) -> CheckpointManifest:
        return self.registry.manifest(version)

    def open_file(self, version: str, name: str) -> contextlib.AbstractContextManager[BinaryIO]:
        return self.registry.file_path(version, name).open("rb")


def api_base(url: str) -> str:
    """``http://host:port`` or a full ``.../api/v1/checkpoints`` URL, as the routes' base."""
    url = url.rstrip("/")
    return url if url.endswith(API_PATH) else url + API_PATH


class HttpSource:
    def __init__(self, url: str, timeout_s: float = HTTP_TIMEOUT_S) -> None:
        self.base = api_base(url)
        self.description = self.base  # one spelling per server, so one cache entry
        self.timeout_s = timeout_s

    def _open(self, path: str) -> BinaryIO:
        url = self.base + path
        try:
            response: BinaryIO = urllib.request.urlopen(url, timeout=self.timeout_s)
            return response
        except urllib.error.HTTPError as err:
            detail = _error_detail(err)
            if err.code == 404:
                raise VersionNotFoundError(f"{url}: not found ({detail})") from None
            raise RegistryError(f"{url}: HTTP {err.code} ({detail})") from None
        except (urllib.error.URLError, OSError) as err:
            reason = getattr(err, "reason", err)
            raise RegistryError(f"cannot reach the registry at {url}: {reason}") from None

    def _json(self, path: str) -> bytes:
        with self._open(path) as response:
            return response.read()

    def listing(self) -> RegistryListing:
        raw = self._json("")
        try:
            return RegistryListing.model_validate_json(raw)
        except ValidationError as err:
            raise RegistryError(describe_validation_error(err, f"listing {self.base}")) from None

    def manifest(self, version: str) -> CheckpointManifest:
        return parse_manifest(self._json(f"/{_quote(version)}"), f"{self.base}/{version}")

    def open_file(self, version: str, name: str) -> contextlib.AbstractContextManager[BinaryIO]:
        return self._open(f"/{_quote(version)}/files/{_quote(name)}")


def _quote(part: str) -> str:
    return urllib.parse.quote(part, safe="")


def _error_detail(err: urllib.error.HTTPError) -> str:
    try:
        body = json.loads(err.read() or b"{}")
    except ValueError:
        return str(err.reason)
    detail = body.get("detail") if isinstance(body, dict) else None
    return str(detail or err.reason)


def is_url(registry: str | Path) -> bool:
    return isinstance(registry, str) and registry.startswith(("http://", "https://"))


def open_source(registry: str | Path) -> Source:
    if is_url(registry):
        return HttpSource(str(registry))
    return DirectorySource(Path(registry))


def list_versions(registry: str | Path) -> RegistryListing:
    return open_source(registry).listing()


# --- fetch into the cache ---------------------------------------------------------------------


def default_cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "ssvtp" / "checkpoints"


def _cache_key(source: Source) -> str:
    # versions are numbered per registry: two registries' v0001 are different checkpoints
    return hashlib.sha256(source.description.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class FetchedCheckpoint:
    path: Path  # a directory holding manifest.json and every verified file
    manifest: CheckpointManifest
    from_cache: bool


def verify_directory(directory: Path, manifest: CheckpointManifest) -> None:
    """Every file of ``manifest`` is in ``directory`` with its size and sha256, else raise."""
    for name, entry in manifest.files.items():
        path = directory / name
        if not path.exists():
            raise ChecksumMismatchError(f"{path} is missing (listed in the manifest)")
        if path.resolve() != directory.resolve() / name or not path.is_file():
            raise ChecksumMismatchError(f"{path} is a symlink or a special file; refused")
        if path.stat().st_size != entry.size:
            raise ChecksumMismatchError(
                f"{path}: size mismatch ({path.stat().st_size} bytes, manifest {entry.size}); "
                "refused"
            )
        digest, size = sha256_file(path)
        if size != entry.size:
            raise ChecksumMismatchError(
                f"{path}: size mismatch ({size} bytes, manifest {entry.size}); refused"
            )
        if digest != entry.sha256:
            raise ChecksumMismatchError(
                f"{path}: sha256 mismatch (manifest {entry.sha256[:16]}..., file "
                f"{digest[:16]}...); the file was altered or corrupted; refused"
            )


def fetch(
    registry: str | Path, version: str = LATEST, cache_dir: Path | None = None
) -> FetchedCheckpoint:
    """A verified local copy of ``version`` (or ``latest``) of ``registry`` in the cache."""
    source = open_source(registry)
    manifest = source.manifest(version)
    if version != LATEST and manifest.version != version:
        raise RegistryError(
            f"{source.description} answered version {manifest.version} for {version}; refused"
        )
    home = (cache_dir or default_cache_dir()) / _cache_key(source)
    target = home / manifest.version
    cached = _cached(target, manifest)
    if cached is not None:
        return cached
    home.mkdir(parents=True, exist_ok=True)
    staging = home / f".fetch-{secrets.token_hex(6)}"
    staging.mkdir()
    try:
        for name, entry in manifest.files.items():
            with source.open_file(manifest.version, name) as stream:
                copy_verified(stream, staging / name, entry, name, source.description)
        atomic_write_bytes(staging / MANIFEST, manifest.model_dump_json(indent=2).encode())
        (home / "source.txt").write_text(source.description + "\n")
        if target.exists():  # a damaged earlier copy: move it aside, then drop it
            trash = home / f".trash-{secrets.token_hex(6)}"
            os.rename(target, trash)
            shutil.rmtree(trash, ignore_errors=True)
        os.rename(staging, target)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return FetchedCheckpoint(path=target, manifest=manifest, from_cache=False)


def _cached(target: Path, manifest: CheckpointManifest) -> FetchedCheckpoint | None:
    try:
        raw = (target / MANIFEST).read_bytes()
    except FileNotFoundError:
        return None
    held = parse_manifest(raw, str(target))
    if held.model_dump() != manifest.model_dump():
        raise ChecksumMismatchError(
            f"the registry's manifest of {manifest.version} differs from the one cached in "
            f"{target}; published versions never change, so one of them was altered; refused "
            "(delete the cached copy to accept the registry's)"
        )
    try:
        verify_directory(target, held)
    except ChecksumMismatchError:
        return None  # the cached copy is damaged: fetch it again
    return FetchedCheckpoint(path=target, manifest=held, from_cache=True)


# --- publish: a directory or a server ----------------------------------------------------------


def publish(
    registry: str | Path,
    networks: Mapping[str, Mapping[str, torch.Tensor]],
    fields: DraftFields,
    token: str | None = None,
) -> CheckpointManifest:
    """Publish ``networks`` to a registry directory, or to a server with the operator token."""
    if not is_url(registry):
        return Registry(Path(registry)).publish(networks, fields)
    token = token or os.environ.get("SSVTP_OPERATOR_TOKEN")
    if not token:
        raise RegistryError(
            "publishing to a URL needs the operator token (token=... or SSVTP_OPERATOR_TOKEN)"
        )
    import tempfile

    with tempfile.TemporaryDirectory(prefix="ssvtp-publish-") as tmp:
        draft = write_networks(Path(tmp), networks, fields)
        return HttpPublisher(str(registry), token).publish(Path(tmp), draft)


class HttpPublisher:
    def __init__(self, url: str, token: str, timeout_s: float = HTTP_TIMEOUT_S) -> None:
        self.base = api_base(url)
        self.token = token
        self.timeout_s = timeout_s

    def _request(self, method: str, path: str, body: bytes, content_type: str) -> Any:
        headers = {"Authorization": f"Bearer {self.token}", "Content-Type": content_type}
        request = urllib.request.Request(
            self.base + path, data=body, method=method, headers=headers
        )
        try:
            with urllib.request.urlopen(request, timeout=self.timeout_s) as response:
                return json.loads(response.read())
        except urllib.error.HTTPError as err:
            raise RegistryError(
                f"{method} {self.base + path}: HTTP {err.code} ({_error_detail(err)})"
            ) from None
        except (urllib.error.URLError, OSError) as err:
            reason = getattr(err, "reason", err)
            raise RegistryError(f"cannot reach the registry at {self.base}: {reason}") from None

    def publish(self, directory: Path, draft: CheckpointDraft) -> CheckpointManifest:
        begun = self._request(
            "POST", "/uploads", draft.model_dump_json().encode(), "application/json"
        )
        upload_id = str(begun["upload_id"])
        for name, entry in draft.files.items():
            with (directory / name).open("rb") as stream:
                request_path = f"/uploads/{upload_id}/files/{_quote(name)}"
                # a file object body is streamed; Content-Length lets the server stop early
                self._put(request_path, stream, entry.size)
        committed = self._request("POST", f"/uploads/{upload_id}/commit", b"", "application/json")
        return CheckpointManifest.model_validate(committed)

    def _put(self, path: str, stream: BinaryIO, size: int) -> None:
        headers = {
            "Authorization": f"Bearer {self.token}",
            "Content-Type": "application/octet-stream",
            "Content-Length": str(size),
        }
        request = urllib.request.Request(
            self.base + path, data=stream, method="PUT", headers=headers
        )
        try:
            with urllib.request.urlopen(request, timeout=self.timeout_s) as response:
                response.read()
        except urllib.error.HTTPError as err:
            raise RegistryError(
                f"PUT {self.base + path}: HTTP {err.code} ({_error_detail(err)})"
            ) from None
        except (urllib.error.URLError, OSError) as err:
            reason = getattr(err, "reason", err)
            raise RegistryError(f"cannot reach the registry at {self.base}: {reason}") from None
