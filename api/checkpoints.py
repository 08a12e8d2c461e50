"""Checkpoint routes: list versions, a version's manifest, its files; publish with the token.

Reading is open. Publishing (a trainer on another machine) takes three calls, all with the
operator token: ``POST /checkpoints/uploads`` with the draft manifest (every file's sha256 and
size), ``PUT /checkpoints/uploads/{id}/files/{name}`` with each file's bytes (hashed on arrival
and refused on any mismatch, or when the file is not safetensors), then
``POST /checkpoints/uploads/{id}/commit``, which publishes the next version atomically and moves
``latest``. :class:`training.registry.HttpPublisher` is the client.
"""

from __future__ import annotations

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
from training.registry import (
    ChecksumMismatchError,
    Registry,
    UploadError,
    VersionNotFoundError,
)

SPOOL_BYTES = 8 * 1024 * 1024  # uploads bigger than this spill from memory to a temp file
NOT_FOUND: dict[int | str, dict[str, object]] = {
    404: {"model": ErrorDetail, "description": "no such version, file or upload"}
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


def _http_error(err: SsvtpError) -> HTTPException:
    if isinstance(err, VersionNotFoundError):
        return HTTPException(status.HTTP_404_NOT_FOUND, detail=str(err))
    if isinstance(err, UploadError) and "unknown upload" in str(err):
        return HTTPException(status.HTTP_404_NOT_FOUND, detail=str(err))
    return HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, detail=str(err))


def checkpoints_router(registry_root: Path) -> APIRouter:
    """Routes over the registry directory ``registry_root`` (created on first publish)."""
    registry = Registry(registry_root)
    router = APIRouter(prefix="/checkpoints", tags=["checkpoints"])

    @router.get("", response_model=RegistryListing)
    def list_versions() -> RegistryListing:
        return registry.listing()

    @router.get("/{version}", response_model=CheckpointManifest, responses=NOT_FOUND)
    def manifest(version: Version) -> CheckpointManifest:
        try:
            return registry.manifest(version)
        except SsvtpError as err:
            raise _http_error(err) from None

    @router.get(
        "/{version}/files/{name}",
        responses={200: {"content": {"application/octet-stream": {}}}, **NOT_FOUND},
        response_class=FileResponse,
    )
    def download(version: Version, name: FileName) -> FileResponse:
        try:
            resolved = registry.manifest(version)
            path = registry.file_path(resolved.version, name)
        except SsvtpError as err:
            raise _http_error(err) from None
        entry = resolved.files[name]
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
            raise _http_error(err) from None
        return UploadStarted(upload_id=upload_id, files=sorted(draft.files))

    @router.put("/uploads/{upload_id}/files/{name}", response_model=FileEntry, responses=REFUSED)
    async def upload_file(
        upload_id: UploadId, name: FileName, request: Request, _: OperatorToken
    ) -> FileEntry:
        try:
            draft = await run_in_threadpool(registry.draft, upload_id)
        except SsvtpError as err:
            raise _http_error(err) from None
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
            except (ChecksumMismatchError, SsvtpError) as err:
                raise _http_error(err) from None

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
            raise _http_error(err) from None

    return router
