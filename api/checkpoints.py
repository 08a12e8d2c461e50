"""Checkpoint routes: list versions, a version's manifest, its files; publish with the token.

Reading is open. Publishing (a trainer on another machine) takes three calls, all with the
operator token: ``POST /checkpoints/uploads`` with the draft manifest (every file's sha256 and
size), ``PUT /checkpoints/uploads/{id}/files/{name}`` with each file's bytes (hashed on arrival
and refused on any mismatch, or when the file is not safetensors), then
``POST /checkpoints/uploads/{id}/commit``, which publishes the next version atomically and moves
``latest``. :class:`training.registry.HttpPublisher` is the client.
"""

from __future__ import annotations

import logging
import tempfile
from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, HTTPException, Request, status
from fastapi import Path as PathParam
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import FileResponse
from pydantic import BaseModel

from api.auth import OperatorToken
from api.errors import ERROR_RESPONSES, ErrorDetail
from schemas.errors import SsvtpError
from schemas.training import CheckpointDraft, CheckpointManifest, FileEntry, RegistryListing
from training.registry import Registry, UploadError, VersionNotFoundError

log = logging.getLogger(__name__)
SPOOL_BYTES = 8 * 1024 * 1024  # uploads bigger than this spill from memory to a temp file
NOT_FOUND: dict[int | str, dict[str, object]] = {
    404: {"model": ErrorDetail, "description": "no such version, file or upload"}
}
DAMAGED: dict[int | str, dict[str, object]] = {
    500: {"model": ErrorDetail, "description": "the version's files on the server are damaged"}
}
REFUSED: dict[int | str, dict[str, object]] = {
    **ERROR_RESPONSES,
    **NOT_FOUND,
    413: {"model": ErrorDetail, "description": "the body is larger than the draft says"},
}

Version = Annotated[str, PathParam(description="vNNNN or 'latest'", max_length=20)]
FileName = Annotated[str, PathParam(description="a file listed in the manifest", max_length=120)]
UploadId = Annotated[str, PathParam(max_length=32)]


class UploadStarted(BaseModel):
    upload_id: str
    files: list[str]


def _not_found(detail: str) -> HTTPException:
    return HTTPException(status.HTTP_404_NOT_FOUND, detail=detail)


def _damaged(version: str, err: SsvtpError) -> HTTPException:
    log.error("checkpoint version %s cannot be served: %s", version, err)
    return HTTPException(
        status.HTTP_500_INTERNAL_SERVER_ERROR,
        f"checkpoint version {version} is damaged on this server",
    )


def _refused(err: SsvtpError) -> HTTPException:
    """An upload refused: its messages name the upload and file, never a server path."""
    if isinstance(err, UploadError) and "unknown upload" in str(err):
        return _not_found(str(err))
    return HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, detail=str(err))


def checkpoints_router(registry_root: Path) -> APIRouter:
    """Routes over the registry directory ``registry_root`` (created on first publish)."""
    registry = Registry(registry_root)
    router = APIRouter(prefix="/checkpoints", tags=["checkpoints"])

    @router.get("", response_model=RegistryListing)
    def list_versions() -> RegistryListing:
        return registry.listing()

    def manifest_of(version: str) -> CheckpointManifest:
        try:
            return registry.manifest(version)
        except VersionNotFoundError:
            raise _not_found(f"no checkpoint version {version!r}") from None
        except SsvtpError as err:
            raise _damaged(version, err) from None

    @router.get("/{version}", response_model=CheckpointManifest, responses={**NOT_FOUND, **DAMAGED})
    def manifest(version: Version) -> CheckpointManifest:
        return manifest_of(version)

    @router.get(
        "/{version}/files/{name}",
        responses={
            200: {"content": {"application/octet-stream": {}}, "description": "the file"},
            **NOT_FOUND,
            **DAMAGED,
        },
        response_class=FileResponse,
    )
    def download(version: Version, name: FileName) -> FileResponse:
        resolved = manifest_of(version)
        entry = resolved.files.get(name)
        if entry is None:
            raise _not_found(f"checkpoint version {resolved.version} has no file {name!r}")
        try:
            path = registry.file_path(resolved.version, name)
        except SsvtpError as err:
            raise _damaged(resolved.version, err) from None
        return FileResponse(
            path,
            media_type="application/octet-stream",
            filename=name,
            headers={
                "ETag": f'"{entry.sha256}"',
                "X-Checksum-Sha256": entry.sha256,
                # a version never changes; `latest` does, so only pinned URLs are cacheable
                "Cache-Control": "public, max-age=31536000, immutable"
                if version != "latest"
                else "no-cache",
            },
        )

    @router.post(
        "/uploads",
        response_model=UploadStarted,
        status_code=status.HTTP_201_CREATED,
        responses=REFUSED,
    )
    def begin_upload(draft: CheckpointDraft, _: OperatorToken) -> UploadStarted:
        try:
            upload_id = registry.begin(draft)
        except SsvtpError as err:
            raise _refused(err) from None
        return UploadStarted(upload_id=upload_id, files=sorted(draft.files))

    @router.put("/uploads/{upload_id}/files/{name}", response_model=FileEntry, responses=REFUSED)
    async def upload_file(
        upload_id: UploadId, name: FileName, request: Request, _: OperatorToken
    ) -> FileEntry:
        try:
            draft = await run_in_threadpool(registry.draft, upload_id)
        except SsvtpError as err:
            raise _refused(err) from None
        if name not in draft.files:
            raise HTTPException(
                status.HTTP_422_UNPROCESSABLE_CONTENT, detail=f"{name!r} is not in the draft"
            )
        limit = draft.files[name].size
        with tempfile.SpooledTemporaryFile(max_size=SPOOL_BYTES) as spool:
            received = 0
            async for chunk in request.stream():
                received += len(chunk)
                if received > limit:
                    raise HTTPException(
                        status.HTTP_413_CONTENT_TOO_LARGE,
                        detail=f"{name} is larger than the {limit} bytes the draft lists",
                    )
                spool.write(chunk)
            spool.seek(0)
            try:
                return await run_in_threadpool(registry.receive, upload_id, name, spool)  # type: ignore[arg-type]
            except SsvtpError as err:
                raise _refused(err) from None

    @router.post(
        "/uploads/{upload_id}/commit",
        response_model=CheckpointManifest,
        status_code=status.HTTP_201_CREATED,
        responses=REFUSED,
    )
    def commit_upload(upload_id: UploadId, _: OperatorToken) -> CheckpointManifest:
        try:
            return registry.commit(upload_id)
        except SsvtpError as err:
            raise _refused(err) from None

    return router
