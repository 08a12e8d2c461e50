"""The app factory: one FastAPI app per server, its state on ``app.state``, no globals.

``create_app(token=..., board=...)`` gives the collector's server (API + operator page);
without a board it serves only what ``extra_routers`` bring (e.g. the dataset mirror).
"""

from __future__ import annotations

from collections.abc import Sequence
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Literal

from fastapi import APIRouter, FastAPI
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, RedirectResponse
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel

from api import collector
from api.errors import document_error_bodies, request_validation_handler
from api.guards import RequestGuard
from collector.board import StatusBoard

try:
    __version__ = version("ssvtp")
except PackageNotFoundError:  # a source tree that is not installed
    __version__ = "0.0.0+unknown"

API_PREFIX = "/api/v1"
STATIC_DIR = Path(__file__).parent / "static"


class Health(BaseModel):
    status: Literal["ok"] = "ok"
    version: str
    collector: bool


def create_app(
    *,
    token: str,
    board: StatusBoard | None = None,
    extra_routers: Sequence[APIRouter] = (),
    sse_poll_s: float = 0.25,
    sse_keepalive_s: float = 15.0,
    allowed_hosts: Sequence[str] = (),
) -> FastAPI:
    """The HTTP app. ``extra_routers`` are mounted under ``/api/v1`` next to the collector's;
    they can use :data:`api.auth.OperatorToken` for their state-changing routes. Every request
    passes :class:`api.guards.RequestGuard` first (Host, token before body, body limits,
    security headers); ``allowed_hosts`` are the host names it answers to besides IP
    addresses and ``localhost``."""
    if not token:
        raise ValueError("the operator token must not be empty")
    app = FastAPI(
        title="SSVTP rig",
        version=__version__,
        description="Collector status and control, operator page. Reading is open; changing "
        "state needs the operator token (DATA_DIR/operator_token) as a bearer token.",
        docs_url="/docs",
        redoc_url=None,
        openapi_url="/openapi.json",
    )
    app.state.operator_token = token
    app.state.board = board
    app.state.stream_settings = collector.StreamSettings(
        poll_s=sse_poll_s, keepalive_s=sse_keepalive_s
    )
    app.state.png_cache = collector.PngCache()
    app.add_exception_handler(RequestValidationError, request_validation_handler)
    app.add_middleware(RequestGuard, token=token, allowed_hosts=allowed_hosts)

    api = APIRouter(prefix=API_PREFIX)

    @api.get("/health", response_model=Health, tags=["meta"])
    def health() -> Health:
        return Health(version=__version__, collector=board is not None)

    if board is not None:
        api.include_router(collector.router)
    for extra in extra_routers:
        api.include_router(extra)
    app.include_router(api)

    if board is not None:
        app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")

        @app.get("/", include_in_schema=False)
        def operator_page() -> FileResponse:
            # no-cache: after an upgrade the phone must not keep running yesterday's script
            return FileResponse(STATIC_DIR / "index.html", headers={"Cache-Control": "no-cache"})
    else:

        @app.get("/", include_in_schema=False)
        def root() -> RedirectResponse:
            return RedirectResponse("/docs")

    document_error_bodies(app)
    return app
