"""The collector's routes: status, event log (also live, as server-sent events), operator
commands, thumbnails and the coverage map.

Every handler talks to the loop only through the :class:`StatusBoard`: reads copy a snapshot under
its lock, commands go into its queue. Nothing here waits on the loop.
"""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from typing import Annotated, Literal

import numpy as np
import numpy.typing as npt
from fastapi import APIRouter, Body, Depends, Header, HTTPException, Query, Request, Response
from fastapi.responses import StreamingResponse
from pydantic import BaseModel

from api.auth import OperatorToken
from api.errors import ERROR_RESPONSES, ErrorDetail, invalid
from api.images import coverage_key, encode_png, render_coverage
from collector.board import Command, StatusBoard
from schemas.collector import CollectorEvent, CollectorStatus, PromptConfirmation

PNG_RESPONSES: dict[int | str, dict[str, object]] = {
    200: {"content": {"image/png": {}}, "description": "a PNG image"},
    304: {"description": "unchanged since the ETag given in If-None-Match"},
    404: {"model": ErrorDetail, "description": "nothing to show yet"},
}


@dataclass
class StreamSettings:
    poll_s: float = 0.25
    keepalive_s: float = 15.0
    retry_ms: int = 2000
    # set when the server stops, so open streams end instead of holding shutdown up
    closing: threading.Event = field(default_factory=threading.Event)
    open_streams: int = 0


class PngCache:
    """The last PNG per image kind, so many viewers of one sample cost one encode."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._items: dict[str, tuple[str, bytes]] = {}

    def get(self, kind: str, key: str) -> bytes | None:
        with self._lock:
            item = self._items.get(kind)
        return item[1] if item is not None and item[0] == key else None

    def put(self, kind: str, key: str, png: bytes) -> None:
        with self._lock:
            self._items[kind] = (key, png)


class Accepted(BaseModel):
    """A command was queued for the loop; its effect shows up in status and events."""

    accepted: Literal[True] = True
    command: str


async def get_board(request: Request) -> StatusBoard:
    board: StatusBoard | None = request.app.state.board
    if board is None:  # the router is only mounted with a board; this guards misuse
        raise HTTPException(503, "no collector is running in this server")
    return board


def get_stream_settings(request: Request) -> StreamSettings:
    settings: StreamSettings = request.app.state.stream_settings
    return settings


def get_png_cache(request: Request) -> PngCache:
    cache: PngCache = request.app.state.png_cache
    return cache


Board = Annotated[StatusBoard, Depends(get_board)]
Streams = Annotated[StreamSettings, Depends(get_stream_settings)]
Pngs = Annotated[PngCache, Depends(get_png_cache)]

router = APIRouter(prefix="/collector", tags=["collector"])


@router.get("/status", response_model=CollectorStatus)
async def status(board: Board) -> Response:
    # async (no thread-pool hop) and pre-serialized: phones polling this must not slow the loop
    return Response(content=board.snapshot_json(), media_type="application/json")


@router.get("/events", response_model=list[CollectorEvent], responses=ERROR_RESPONSES)
def events(
    board: Board,
    after: Annotated[int, Query(ge=0, description="only events with a larger seq")] = 0,
    limit: Annotated[int, Query(ge=1, le=500)] = 200,
) -> Response:
    body = ",".join(event_json(item) for item in board.events_since(after, limit=limit))
    return Response(content=f"[{body}]", media_type="application/json")


def _jsonable(value: object) -> object:
    """numpy scalars and arrays in an event's free-form data become plain JSON, anything else
    its repr: one odd value must not break the stream for every viewer."""
    tolist = getattr(value, "tolist", None)
    return tolist() if callable(tolist) else repr(value)


def event_json(item: CollectorEvent) -> str:
    return item.model_dump_json(fallback=_jsonable)


def _sse(*, data: str, event: str | None = None, id: int | None = None) -> bytes:
    lines = []
    if id is not None:
        lines.append(f"id: {id}")
    if event is not None:
        # a kind is a word by contract; a stray newline must not forge extra fields
        lines.append("event: " + "".join(event.split()))
    lines.extend(f"data: {line}" for line in data.splitlines() or [""])
    return ("\n".join(lines) + "\n\n").encode()


def _start_seq(board: StatusBoard, last_event_id: str | None, after: int | None) -> int:
    start = after or 0
    if last_event_id is not None:
        try:
            start = max(0, int(last_event_id.strip()))
        except ValueError:
            start = 0
    held = board.events_since(0)
    # a Last-Event-ID beyond anything held means the collector restarted its count: replay
    if held and start > held[-1].seq:
        start = 0
    return start


async def _event_stream(
    request: Request, board: StatusBoard, settings: StreamSettings, start_seq: int
) -> AsyncIterator[bytes]:
    settings.open_streams += 1
    try:
        yield f"retry: {settings.retry_ms}\n\n".encode()
        last_seq = start_seq
        last_updated: float | None = None
        last_sent = time.monotonic()
        while not settings.closing.is_set():
            chunks: list[bytes] = []
            while True:  # drain a long backlog in one go, 200 at a time
                batch = board.events_since(last_seq)
                for item in batch:
                    chunks.append(_sse(id=item.seq, event=item.kind, data=event_json(item)))
                    last_seq = item.seq
                if len(batch) < 200:
                    break
            snapshot = board.snapshot()
            if snapshot.updated_unix != last_updated:
                last_updated = snapshot.updated_unix
                chunks.append(_sse(event="status", data=snapshot.model_dump_json()))
            now = time.monotonic()
            if chunks:
                yield b"".join(chunks)
                last_sent = now
            elif now - last_sent >= settings.keepalive_s:
                yield b": keep-alive\n\n"  # proxies and phones drop silent connections
                last_sent = now
            if await request.is_disconnected():
                break
            await asyncio.sleep(settings.poll_s)
    finally:
        settings.open_streams -= 1


@router.get(
    "/events/stream",
    response_class=StreamingResponse,
    responses={
        200: {
            "content": {"text/event-stream": {}},
            "description": "server-sent events: one per CollectorEvent (id = seq, event = kind, "
            "data = the event as JSON) and an event 'status' (data = CollectorStatus) on every "
            "change of the status",
        }
    },
)
async def event_stream(
    request: Request,
    board: Board,
    settings: Streams,
    after: Annotated[
        int | None, Query(ge=0, description="start after this seq (Last-Event-ID wins)")
    ] = None,
    last_event_id: Annotated[str | None, Header()] = None,
) -> StreamingResponse:
    start = _start_seq(board, last_event_id, after)
    return StreamingResponse(
        _event_stream(request, board, settings, start),
        media_type="text/event-stream",
        headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
    )


@router.post(
    "/prompts/{prompt_id}/confirm",
    status_code=202,
    response_model=Accepted,
    responses={
        **ERROR_RESPONSES,
        404: {"model": ErrorDetail, "description": "no such prompt is waiting"},
    },
)
def confirm(
    prompt_id: str,
    board: Board,
    _: OperatorToken,
    confirmation: Annotated[PromptConfirmation | None, Body()] = None,
) -> Accepted:
    """Answer the prompt the collector is waiting on (surface reset or fault)."""
    confirmation = confirmation or PromptConfirmation()
    current = board.snapshot().prompt
    if current is None:
        raise HTTPException(404, f"no prompt is waiting (asked to confirm {prompt_id!r})")
    if current.id != prompt_id:
        raise HTTPException(
            404,
            f"prompt {prompt_id!r} is not waiting; the current prompt is {current.id!r} "
            f"({current.title})",
        )
    if current.needs_description and not confirmation.description:
        raise invalid(
            ("body", "description"),
            "describe the new surface (at least 3 characters): it goes into the round's metadata",
            "description_required",
        )
    board.submit(Command("confirm", prompt_id, confirmation))
    return Accepted(command="confirm")


def _command_route(name: Literal["pause", "resume", "stop"], doc: str) -> None:
    def handler(board: Board, _: OperatorToken) -> Accepted:
        board.submit(Command(name))
        return Accepted(command=name)

    handler.__name__ = name
    handler.__doc__ = doc
    router.add_api_route(
        f"/{name}",
        handler,
        methods=["POST"],
        status_code=202,
        response_model=Accepted,
        responses=ERROR_RESPONSES,
        summary=name.capitalize(),
    )


_command_route("pause", "Pause after the sample in flight; nothing is lost.")
_command_route("resume", "Resume collecting after a pause.")
_command_route("stop", "Finish the sample in flight, close the shard and stop the daemon.")


def _png(request: Request, png: bytes, etag: str) -> Response:
    headers = {"ETag": etag, "Cache-Control": "no-cache"}
    if etag in (request.headers.get("if-none-match") or ""):
        return Response(status_code=304, headers=headers)
    return Response(content=png, media_type="image/png", headers=headers)


def _thumbnail(request: Request, board: StatusBoard, cache: PngCache, kind: str) -> Response:
    thumbs = board.thumbnails()
    image: npt.NDArray[np.uint8] | None = thumbs.camera if kind == "camera" else thumbs.tactile
    if image is None or thumbs.sample_id is None:
        raise HTTPException(404, f"no {kind} image yet: the first sample has not been taken")
    png = cache.get(kind, thumbs.sample_id)
    if png is None:
        png = encode_png(image, rgb=kind == "tactile")  # tactile frames are RGB by contract
        cache.put(kind, thumbs.sample_id, png)
    return _png(request, png, f'"{kind}-{thumbs.sample_id}"')


@router.get("/thumbnails/camera.png", response_class=Response, responses=PNG_RESPONSES)
def camera_thumbnail(request: Request, board: Board, cache: Pngs) -> Response:
    """The latest sample's camera image (grayscale)."""
    return _thumbnail(request, board, cache, "camera")


@router.get("/thumbnails/tactile.png", response_class=Response, responses=PNG_RESPONSES)
def tactile_thumbnail(request: Request, board: Board, cache: Pngs) -> Response:
    """The latest sample's tactile image."""
    return _thumbnail(request, board, cache, "tactile")


@router.get("/coverage.png", response_class=Response, responses=PNG_RESPONSES)
def coverage(request: Request, board: Board, cache: Pngs) -> Response:
    """The current round's grid seen from above (y up): grey pending, green done, orange
    skipped, blue the point being sampled."""
    current = board.coverage()
    if current is None:
        raise HTTPException(404, "no round is in progress")
    key = coverage_key(current)
    png = cache.get("coverage", key)
    if png is None:
        png = encode_png(render_coverage(current), rgb=False)
        cache.put("coverage", key, png)
    return _png(request, png, f'"coverage-{key}"')
