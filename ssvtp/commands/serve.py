"""``ssvtp serve``: the dataset (and checkpoint) service without a collector: a public mirror."""

from __future__ import annotations

import argparse
import signal
import threading
from pathlib import Path
from types import FrameType
from typing import Any


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "serve",
        help="serve dataset versions (and checkpoints) over HTTP, without a collector",
        description="Serve the versions in DATA/datasets (manifests, shards with Range and "
        "ETag, streamed archives) under /api/v1; OpenAPI at /docs.",
    )
    parser.add_argument("--data", type=Path, default=Path("data"), help="data directory")
    parser.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1)")
    parser.add_argument("--port", type=int, default=8766, help="port (0 picks a free one)")
    parser.add_argument(
        "--allowed-host",
        action="append",
        default=[],
        metavar="NAME",
        help="a host name to answer to besides IP addresses and localhost (repeatable; the "
        "mirror's public name behind a proxy, say)",
    )
    parser.set_defaults(handler=run)


def routers(data_dir: Path) -> list[Any]:
    """The routers a mirror serves (one line per service). Shards of versions made from an
    S3 prefix that have no local copy are streamed from the bucket (standard AWS settings:
    credentials, AWS_ENDPOINT_URL; the s3 extra)."""
    from api.checkpoints import checkpoints_router
    from api.datasets import dataset_router
    from schemas.object_store import s3_client

    return [
        dataset_router(data_dir, object_store=s3_client),
        checkpoints_router(data_dir / "checkpoints"),
    ]


def run(args: argparse.Namespace) -> int:
    from api.app import create_app
    from api.auth import ensure_token
    from api.server import start_server
    from schemas.errors import SsvtpError

    if not args.data.is_dir():
        raise SsvtpError(f"{args.data} is not a directory")
    token, _ = ensure_token(args.data)  # state-changing routes (publishing) need it
    server = start_server(
        create_app(token=token, extra_routers=routers(args.data), allowed_hosts=args.allowed_host),
        args.host,
        args.port,
    )
    print(f"ssvtp serve: {server.url}/api/v1/datasets (data {args.data})", flush=True)
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        while not stop.wait(0.5):
            if not server.thread.is_alive():
                raise SsvtpError("the HTTP server stopped unexpectedly")
    finally:
        server.stop()
    return 0
