"""Dataset routes: versions, manifests, shard downloads (Range, ETag) and streamed archives.

Only names in a version's manifest are served: a request names a version id and a manifest path,
the path is looked up in the manifest (never joined onto the data directory first), and the file
must resolve inside the data directory. Anything else is a 404, whatever the path holds.

Shard ETags are the sha256 from the manifest (strong: byte-identical content), so a client can
resume with ``If-Range`` and skip with ``If-None-Match``. Invalid or unsatisfiable ranges get 416.
The archive of a version is a tar laid out from the files (:mod:`dataset.archive`): exact
Content-Length, deterministic bytes, single-range requests for resuming, nothing buffered.

Memory is bounded per download (one read of at most 1 MiB in flight, the file opened only for
that read) and in total: at most ``max_downloads`` shard or archive downloads run at once, the
next one gets 503 with ``Retry-After``; a slot is freed the moment its client disconnects.
Errors name the version and the manifest entry, never a path on the server.
"""

from __future__ import annotations

import logging
import re
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Annotated, Any

import anyio
from fastapi import APIRouter, Header, HTTPException, Request, Response, status
from fastapi.responses import FileResponse
from pydantic import BaseModel
from starlette.types import Receive, Scope, Send

from api.errors import ErrorDetail
from dataset.archive import ArchivePlan, FileRegion, archive_root, plan_archive
from dataset.errors import DatasetError, VersionNotFoundError
from dataset.manifest import MANIFEST_NAME, Manifest, ShardEntry
from dataset.s3 import object_of, object_size, open_object_range
from dataset.versions import DatasetStore
from schemas.errors import SsvtpError

FILE_CHUNK = 1024 * 1024  # Starlette's 64 KiB default costs half the throughput on loopback
MAX_DOWNLOADS = 32  # at once, shards and archives together: at most ~1 MiB in memory each
RETRY_AFTER_S = 5
_RANGE_NUMBER_DIGITS = 19  # a byte offset past 2^63 is no offset (and int() of 5000 digits raises)

log = logging.getLogger(__name__)
NOT_FOUND: dict[int | str, dict[str, Any]] = {
    404: {"model": ErrorDetail, "description": "no such version, or the name is not in it"}
}
BUSY: dict[int | str, dict[str, Any]] = {
    503: {"model": ErrorDetail, "description": "too many downloads at once; see Retry-After"}
}
DAMAGED: dict[int | str, dict[str, Any]] = {
    500: {"model": ErrorDetail, "description": "the version's files on the server are damaged"}
}


class VersionSummary(BaseModel):
    id: str
    created_unix: float
    description: str
    source: str
    samples: int
    shards: int
    bytes: int
    train_rounds: list[int]
    test_rounds: list[int]


class DownloadSlots:
    """How many downloads may stream at once; each holds one slot until it ends or drops."""

    def __init__(self, limit: int) -> None:
        self.limit = limit
        self._free = threading.BoundedSemaphore(limit)

    def take(self) -> None:
        if not self._free.acquire(blocking=False):
            raise HTTPException(
                status.HTTP_503_SERVICE_UNAVAILABLE,
                f"{self.limit} downloads are running; retry in a few seconds (downloads resume "
                "with Range)",
                headers={"Retry-After": str(RETRY_AFTER_S)},
            )

    def give_back(self) -> None:
        self._free.release()


class _SlotFile(FileResponse):
    """A shard download that gives its slot back however it ends (Starlette closes the file
    when the client goes away)."""

    chunk_size = FILE_CHUNK

    def __init__(self, path: Path, slots: DownloadSlots, **kwargs: Any) -> None:
        super().__init__(path, **kwargs)
        self._slots = slots

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        try:
            await super().__call__(scope, receive, send)
        finally:
            self._slots.give_back()


Pieces = Iterator[bytes | FileRegion]  # an archive's plan, or an object's body


def _next_body(pieces: Pieces) -> bytes | None:
    """The next piece's bytes (a file region is read now, its file opened for that read only)."""
    piece = next(pieces, None)
    return piece.read() if isinstance(piece, FileRegion) else piece


class _BoundedStream(Response):
    """A body streamed one piece (at most 1 MiB) at a time, each read in a worker thread; the
    stream stops the moment the client disconnects, holding nothing open, and gives its
    download slot back however it ends."""

    def __init__(
        self, pieces: Pieces, slots: DownloadSlots, status_code: int, headers: dict[str, str]
    ) -> None:
        super().__init__(status_code=status_code, headers=headers)
        self._pieces, self._slots = pieces, slots

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        try:
            async with anyio.create_task_group() as group:

                async def watch_for_disconnect() -> None:
                    while (await receive())["type"] != "http.disconnect":
                        pass
                    group.cancel_scope.cancel()

                group.start_soon(watch_for_disconnect)
                await self._stream(send)
                group.cancel_scope.cancel()
        finally:
            close = getattr(self._pieces, "close", None)
            if close is not None:
                close()  # a generator's own cleanup (an object body's connection) runs now
            self._slots.give_back()

    async def _stream(self, send: Send) -> None:
        await send(
            {"type": "http.response.start", "status": self.status_code, "headers": self.raw_headers}
        )
        while (body := await anyio.to_thread.run_sync(_next_body, self._pieces)) is not None:
            await send({"type": "http.response.body", "body": body, "more_body": True})
            del body  # a dropped stream's frames may outlive it: they keep no data
        await send({"type": "http.response.body", "body": b"", "more_body": False})


def _bounded_stream(
    request: Request,
    slots: DownloadSlots,
    headers: dict[str, str],
    size: int,
    range_header: str | None,
    pieces: Callable[[int, int], Pieces],
    media_type: str,
) -> Response:
    """``size`` bytes, or the one range asked (several ranges: all of it), in a download slot."""
    start, end, code = 0, size, status.HTTP_200_OK
    if range_header is not None:
        ranges = parse_ranges(range_header, size)
        if ranges is None:
            return _unsatisfiable(size)
        if len(ranges) == 1:
            start, end = ranges[0]
            code = status.HTTP_206_PARTIAL_CONTENT
            headers["Content-Range"] = f"bytes {start}-{end - 1}/{size}"
    headers["Content-Length"] = str(end - start)
    headers["Content-Type"] = media_type
    if request.method == "HEAD":
        return Response(status_code=code, headers=headers)
    slots.take()
    return _BoundedStream(pieces(start, end), slots, code, headers)


_RANGE_SPEC = re.compile(
    rf"^\s*(\d{{0,{_RANGE_NUMBER_DIGITS}}})\s*-\s*(\d{{0,{_RANGE_NUMBER_DIGITS}}})\s*$"
)


def parse_ranges(header: str, size: int) -> list[tuple[int, int]] | None:
    """``Range: bytes=...`` -> [(start, end_exclusive), ...]; None if invalid or unsatisfiable.

    RFC 9110: a range whose first byte is past the end is unsatisfiable; a last byte past the end
    is clipped; ``-n`` is the last n bytes.
    """
    unit, _, specs = header.partition("=")
    if unit.strip().lower() != "bytes" or not specs.strip():
        return None
    ranges = []
    for spec in specs.split(","):
        match = _RANGE_SPEC.match(spec)
        if match is None:
            return None
        first, last = match.groups()
        if first == "" and last == "":
            return None
        if first == "":
            n = int(last)
            if n == 0:
                return None
            ranges.append((max(0, size - n), size))
            continue
        start = int(first)
        end = size if last == "" else int(last) + 1
        if start >= size or end <= start:
            return None
        ranges.append((start, min(end, size)))
    return ranges


def _etag_matches(header: str | None, etag: str) -> bool:
    """If-None-Match uses the weak comparison: W/"x" matches "x"."""
    if header is None:
        return False
    if header.strip() == "*":
        return True
    bare = etag.removeprefix("W/")
    return any(tag.strip().removeprefix("W/") == bare for tag in header.split(","))


def _not_found(detail: str) -> HTTPException:
    return HTTPException(status_code=status.HTTP_404_NOT_FOUND, detail=detail)


def _unsatisfiable(size: int) -> Response:
    return Response(
        status_code=status.HTTP_416_RANGE_NOT_SATISFIABLE,
        headers={"Content-Range": f"bytes */{size}", "Accept-Ranges": "bytes"},
    )


def _damaged(manifest_id: str, err: Exception) -> HTTPException:
    log.error("dataset version %s cannot be served: %s", manifest_id, err)
    return HTTPException(
        status.HTTP_500_INTERNAL_SERVER_ERROR,
        f"dataset version {manifest_id} is damaged on this server; its operator should run "
        f"`ssvtp dataset verify {manifest_id}`",
    )


def _get_and_head(
    router: APIRouter,
    path: str,
    endpoint: Callable[..., Response],
    name: str,
    summary: str,
    media_type: str,
) -> None:
    """One download endpoint as a GET and a HEAD operation, each with its own OpenAPI
    operation id, and the answers it gives."""
    responses: dict[int | str, dict[str, Any]] = {
        200: {"content": {media_type: {}}, "description": "all of it"},
        206: {"content": {media_type: {}}, "description": "the byte range asked for"},
        304: {"description": "unchanged (If-None-Match)"},
        416: {"description": "invalid or unsatisfiable Range"},
        **NOT_FOUND,
        **DAMAGED,
        **BUSY,
    }
    for method in ("GET", "HEAD"):
        router.add_api_route(
            path,
            endpoint,
            methods=[method],
            operation_id=f"{method.lower()}_{name}",
            summary=summary,
            response_class=Response,
            responses=responses,
        )


def dataset_router(
    data_dir: Path,
    object_store: Callable[[], Any] | None = None,
    max_downloads: int = MAX_DOWNLOADS,
) -> APIRouter:
    """The routes serving the versions of ``data_dir`` (mount under /api/v1).

    ``object_store`` (a factory of an S3 client, called once when first needed): a shard of a
    version made from an S3 prefix (manifest path ``s3/<bucket>/<key>``) that has no local copy
    is streamed from its object, with the same ETag and Range answers and the same bounds."""
    store = DatasetStore(data_dir)
    clients: list[Any] = []

    def objects() -> Any:
        if object_store is None:
            return None
        if not clients:
            clients.append(object_store())
        return clients[0]

    router = APIRouter(prefix="/datasets", tags=["datasets"])
    cache: dict[str, tuple[int, Manifest]] = {}
    slots = DownloadSlots(max_downloads)

    def manifest_of(version: str) -> Manifest:
        try:
            if version == "latest":
                return store.latest()
            path = store.manifest_path(version)
            stamp = path.stat().st_mtime_ns
            hit = cache.get(version)
            if hit is not None and hit[0] == stamp:
                return hit[1]
            manifest = store.load(version)
            cache[version] = (stamp, manifest)
            return manifest
        except (VersionNotFoundError, FileNotFoundError):
            raise _not_found(f"no dataset version {version!r}") from None
        except DatasetError as err:  # a manifest that fails its own hash is not served
            raise _damaged(version, err) from None

    @router.get("", response_model=list[VersionSummary], summary="dataset versions")
    def list_versions() -> list[VersionSummary]:
        return [
            VersionSummary(
                id=m.id,
                created_unix=m.created_unix,
                description=m.description,
                source=m.source,
                samples=m.samples,
                shards=len(m.shards),
                bytes=m.total_bytes,
                train_rounds=m.splits.train,
                test_rounds=m.splits.test,
            )
            for m in store.manifests()
        ]

    @router.get(
        "/{version}",
        response_model=Manifest,
        summary="a version's manifest",
        responses={**NOT_FOUND, **DAMAGED},
    )
    def get_manifest(version: str) -> Manifest:
        """``latest`` names the newest version; the answer always carries the concrete id."""
        return manifest_of(version)

    def get_file(
        version: str,
        path: str,
        request: Request,
        range_header: Annotated[str | None, Header(alias="range")] = None,
        if_range: Annotated[str | None, Header()] = None,
        if_none_match: Annotated[str | None, Header()] = None,
    ) -> Response:
        manifest = manifest_of(version)
        entry = manifest.shard(path)
        file = store.file_path(manifest, path) if entry is not None else None
        if entry is not None and file is None and object_of(path) is not None:
            return _from_object_store(
                manifest, entry, request, range_header, if_range, if_none_match
            )
        if entry is None or file is None:
            raise _not_found(f"{path!r} is not a file of dataset version {manifest.id}")
        size = file.stat().st_size
        if size != entry.bytes:
            raise _damaged(manifest.id, DatasetError(f"{path}: {size} bytes, not {entry.bytes}"))
        headers = {"ETag": entry.etag, "Cache-Control": "public, max-age=31536000, immutable"}
        if _etag_matches(if_none_match, entry.etag):
            return Response(status_code=status.HTTP_304_NOT_MODIFIED, headers=headers)
        if range_header is not None and parse_ranges(range_header, size) is None:
            return _unsatisfiable(size)
        slots.take()
        return _SlotFile(
            file,
            slots,
            headers=headers,
            media_type="application/octet-stream",
            filename=Path(path).name,
        )

    def _from_object_store(
        manifest: Manifest,
        entry: ShardEntry,
        request: Request,
        range_header: str | None,
        if_range: str | None,
        if_none_match: str | None,
    ) -> Response:
        located = object_of(entry.path)
        assert located is not None
        bucket, key = located
        try:
            client = objects()
            size = object_size(client, bucket, key) if client is not None else None
        except SsvtpError as err:  # no boto3: the s3 extra is not installed here
            log.error("dataset version %s: %s", manifest.id, err)
            raise HTTPException(
                status.HTTP_503_SERVICE_UNAVAILABLE,
                f"{entry.path} of dataset version {manifest.id} lives in an object store this "
                "server cannot reach",
            ) from None
        if size is None:
            raise _not_found(
                f"{entry.path} of dataset version {manifest.id} is gone from its store"
            )
        if size != entry.bytes:
            raise _damaged(
                manifest.id, DatasetError(f"{entry.path}: {size} bytes, not {entry.bytes}")
            )
        headers = {
            "ETag": entry.etag,
            "Accept-Ranges": "bytes",
            "Cache-Control": "public, max-age=31536000, immutable",
        }
        if _etag_matches(if_none_match, entry.etag):
            return Response(status_code=status.HTTP_304_NOT_MODIFIED, headers=headers)
        use_range = range_header is not None and (
            if_range is None or if_range.strip() == entry.etag
        )
        return _bounded_stream(
            request,
            slots,
            headers,
            size,
            range_header if use_range else None,
            lambda start, end: open_object_range(client, bucket, key, start, end),
            "application/octet-stream",
        )

    _get_and_head(
        router,
        "/{version}/files/{path:path}",
        get_file,
        "dataset_file",
        "one file of a version (Range, ETag)",
        "application/octet-stream",
    )

    def get_archive(
        version: str,
        request: Request,
        range_header: Annotated[str | None, Header(alias="range")] = None,
        if_range: Annotated[str | None, Header()] = None,
        if_none_match: Annotated[str | None, Header()] = None,
    ) -> Response:
        manifest = manifest_of(version)
        try:
            plan: ArchivePlan = plan_archive(store, manifest)
        except DatasetError as err:
            raise _damaged(manifest.id, err) from None
        etag = f'"tar-{manifest.id}"'
        name = f"{archive_root(manifest)}.tar"
        headers = {
            "ETag": etag,
            "Accept-Ranges": "bytes",
            "Content-Disposition": f'attachment; filename="{name}"',
            "Content-Type": "application/x-tar",
        }
        if _etag_matches(if_none_match, etag):
            return Response(status_code=status.HTTP_304_NOT_MODIFIED, headers=headers)
        use_range = range_header is not None and (if_range is None or if_range.strip() == etag)
        return _bounded_stream(
            request,
            slots,
            headers,
            plan.size,
            range_header if use_range else None,
            plan.pieces,
            "application/x-tar",
        )

    _get_and_head(
        router,
        "/{version}/archive.tar",
        get_archive,
        "dataset_archive",
        "the whole version as a tar, streamed",
        "application/x-tar",
    )

    return router


__all__ = ["MANIFEST_NAME", "VersionSummary", "dataset_router", "parse_ranges"]
