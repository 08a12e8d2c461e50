"""``ssvtp collect``: the collection daemon and its HTTP server (operator page and API)."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from pathlib import Path
from types import FrameType
from typing import Any

from schemas.config import Settings, load_config
from schemas.files import require_writable_dir
from schemas.shards import SHARD_DIR
from schemas.sim import SCENE_PRESETS

PROGRESS_EVERY_S = 10.0
EVENT_POLL_S = 0.2
FINAL_STATE_GRACE_S = 1.5
# every acknowledged sample is logged: one line per few seconds on a real rig, and the journal
# then says exactly what was acknowledged before any crash
LOGGED_EVENT_KINDS = {"state", "round", "prompt", "fault", "skip", "info", "sample"}


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "collect",
        help="run the collector daemon (sim rig unless configured otherwise) and its web page",
        description="Collect aligned camera/tactile pairs over the jittered grid, round after "
        "round, into crash-safe MCAP shards; serve the operator page and API.",
    )
    parser.add_argument("--config", type=Path, help="TOML configuration file")
    parser.add_argument("--data", type=Path, help="data directory (default: ./data)")
    parser.add_argument("--host", help="bind address (default 127.0.0.1)")
    parser.add_argument("--port", type=int, help="HTTP port (default 8765; 0 picks a free one)")
    parser.add_argument("--target", type=int, help="stop after this many pairs (default 4500)")
    parser.add_argument("--seed", type=int, help="seed of the grids and sim surfaces")
    parser.add_argument(
        "--auto-reset", action="store_true", help="the sim rig lays out each new surface itself"
    )
    parser.add_argument("--realtime", action="store_true", help="pace the sim arm to wall time")
    parser.add_argument("--scene", choices=SCENE_PRESETS, help="sim surface preset")
    parser.add_argument(
        "--upload",
        metavar="S3_URL",
        help="copy each finished shard to s3://bucket/prefix/<rig id>/ (the s3 extra)",
    )
    parser.add_argument("--rig-id", help="this rig's folder in the shard store (with --upload)")
    parser.add_argument("--json", action="store_true", help="print the final summary as JSON")
    parser.set_defaults(handler=run)


def _overrides(args: argparse.Namespace) -> dict[str, Any]:
    collector: dict[str, Any] = {}
    if args.data is not None:
        collector["data_dir"] = str(args.data)
    if args.target is not None:
        collector["target_pairs"] = args.target
    if args.seed is not None:
        collector["seed"] = args.seed
    if args.auto_reset:
        collector["auto_reset"] = True
    http: dict[str, Any] = {}
    if args.host is not None:
        http["host"] = args.host
    if args.port is not None:
        http["port"] = args.port
    if http:
        collector["http"] = http
    if args.upload is not None or args.rig_id is not None:
        upload: dict[str, Any] = {}
        if args.upload is not None:
            upload["url"] = args.upload
        if args.rig_id is not None:
            upload["rig_id"] = args.rig_id
        collector["upload"] = upload
    rig: dict[str, Any] = {}
    if args.realtime:
        rig["arm"] = {"type": "sim", "realtime": True}
    if args.scene is not None:
        rig["sim"] = {"scene": {"preset": args.scene}}
    if args.seed is not None:
        rig.setdefault("sim", {}).setdefault("scene", {})["seed"] = args.seed
    return {"collector": collector, "rig": rig}


def run(args: argparse.Namespace) -> int:
    # imported here so `ssvtp --help` stays fast
    from api.app import create_app
    from api.auth import ensure_token
    from api.server import start_server
    from collector.board import StatusBoard
    from collector.daemon import CollectorDaemon, initial_status
    from hardware.registry import make_rig

    settings = load_config(Settings, args.config, overrides=_overrides(args))
    config = settings.collector
    # before anything else: on a read-only directory everything after would fail obscurely
    require_writable_dir(config.data_dir / SHARD_DIR, "the data directory's shard folder")
    rig = make_rig(settings.rig)
    board = StatusBoard(status=initial_status(config, rig))
    daemon = CollectorDaemon(config, rig, board)

    token, created = ensure_token(config.data_dir)
    from ssvtp.commands.serve import routers

    app = create_app(
        token=token,
        board=board,
        extra_routers=routers(config.data_dir),
        allowed_hosts=config.http.allowed_hosts,
    )
    server = start_server(app, config.http.host, config.http.port)
    url = f"http://{config.http.host}:{server.port}/"
    print(f"ssvtp collect: operator page {url}", flush=True)
    if created:
        print(
            f"ssvtp collect: operator token {token} (saved to "
            f"{config.data_dir / 'operator_token'}; shown only this once)",
            flush=True,
        )
    else:
        print(f"ssvtp collect: operator token in {config.data_dir / 'operator_token'}", flush=True)

    def on_signal(signum: int, frame: FrameType | None) -> None:
        print(
            f"ssvtp collect: {signal.Signals(signum).name}: finishing the sample in flight",
            file=sys.stderr,
            flush=True,
        )
        daemon.request_stop()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    done = threading.Event()
    printer = threading.Thread(target=_print_progress, args=(board, done), daemon=True)
    printer.start()
    try:
        status = daemon.run()
        # open operator pages poll every quarter second: let them see the final state
        time.sleep(FINAL_STATE_GRACE_S)
    finally:
        done.set()
        printer.join(timeout=2)
        server.stop()
    final = board.snapshot()
    if args.json:
        print(final.model_dump_json(indent=2))
    else:
        print(
            f"ssvtp collect: {final.state.value}: {final.acknowledged} pairs in "
            f"{final.shards} shards under {config.data_dir}",
            flush=True,
        )
    return status


def _print_progress(board: Any, done: threading.Event) -> None:
    """Log lines for the terminal and the journal: events as they come, progress periodically."""
    seen = 0
    last_count = -1
    next_progress = 0.0
    while True:
        finished = done.wait(EVENT_POLL_S)
        for event in board.events_since(seen):
            seen = event.seq
            if event.kind in LOGGED_EVENT_KINDS:
                print(f"[{event.kind}] {event.message}", flush=True)
        status = board.snapshot()
        now = time.monotonic()
        if status.acknowledged != last_count and (now >= next_progress or finished):
            last_count = status.acknowledged
            next_progress = now + PROGRESS_EVERY_S
            rate = f"{status.rate_per_min:.1f}/min" if status.rate_per_min else "-"
            eta = f", ETA {status.eta_s / 60:.1f} min" if status.eta_s else ""
            print(
                f"[progress] {status.acknowledged}/{status.target} pairs, {rate}{eta}", flush=True
            )
        if finished:
            return
