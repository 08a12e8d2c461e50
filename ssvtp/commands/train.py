"""``ssvtp train``: train on the collected shards and publish a checkpoint version.

Once (default): freeze the finished shards into a dataset version (or use ``--dataset-version``),
train from scratch or from ``--pretrained imagenet`` / a weights file, and publish one version whose
manifest names the dataset version and every shard's sha256. ``--from VERSION``: start instead
from that version's networks in ``--registry`` (a second stage with another configuration, for
example) and publish the result as its child, its held-out score beside the parent's.
``--watch``: poll the shards and publish the next version from the latest one whenever
``--watch-min-new`` new acknowledged samples exist and validation did not regress
(:mod:`training.gate` says exactly what it compares).

Runs live in ``DATA/training/runs/<dataset>-<config>-<parent>`` (``--run-dir`` elsewhere): the
same command after a kill resumes the run and never publishes it twice. One process; for several
GPUs or nodes use ``torchrun`` with the trainer's entry point.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from types import FrameType
from typing import Any, get_args

from schemas.config import Settings, load_config
from schemas.errors import SsvtpError
from schemas.training import BackboneName, TrainingConfig

BACKBONES: tuple[str, ...] = get_args(BackboneName)


class TrainCommandError(SsvtpError):
    """A mistake in the command line; the message says which."""


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "train",
        help="train on the shards and publish a checkpoint version (--watch: as data grows)",
        description="Train on the collected shards and publish a checkpoint version; --watch: "
        "publish the next one from the latest as new shards land.",
    )
    p.add_argument("--data", type=Path, default=Path("data"), help="data directory")
    p.add_argument("--registry", required=True, help="registry directory or http(s) URL")
    p.add_argument("--dataset-version", help="train on this version (id, prefix, 'latest')")
    p.add_argument(
        "--source",
        help="s3://bucket/prefix: train on every rig's shards stored there (copied into "
        "DATA/s3/ and frozen into a version; the s3 extra)",
    )
    p.add_argument("--backbone", help=f"encoder and rotation backbone: {', '.join(BACKBONES)}")
    p.add_argument(
        "--pretrained",
        help="starting weights of every backbone: imagenet (torchvision's, from the torch "
        "cache), a local weights file, or random",
    )
    p.add_argument(
        "--from",
        dest="from_version",
        metavar="VERSION",
        help="start from this version of --registry (vNNNN or 'latest'): its encoders, and its "
        "rotation network where it has one; published as its child",
    )
    p.add_argument("--epochs", type=int, help="contrastive and rotation epochs")
    p.add_argument("--batch-size", type=int, help="contrastive batch (the rotation one: config)")
    p.add_argument("--config", type=Path, help="TOML file; its [training] table is used")
    p.add_argument("--run-dir", type=Path, help="where runs live (default DATA/training/runs)")
    p.add_argument("--test-fraction", type=float, default=0.1, help="held-out rounds fraction")
    p.add_argument("--watch", action="store_true", help="keep training as new shards land")
    p.add_argument("--watch-min-new", type=int, default=100, help="new samples that trigger")
    p.add_argument("--watch-interval-s", type=float, default=30.0, help="seconds between polls")
    p.add_argument(
        "--watch-tolerance",
        type=float,
        default=None,
        help="publish if the candidate's mean top-1 retrieval >= the parent's minus this (0.02)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--json", action="store_true", help="print results as JSON")
    p.set_defaults(handler=_train)


def _overrides(args: argparse.Namespace) -> dict[str, Any]:
    found: dict[str, dict[str, Any]] = {"encoder": {}, "optim": {}, "rotation": {}, "run": {}}
    if args.backbone is not None:
        if args.backbone not in BACKBONES:
            raise TrainCommandError(
                f"unknown backbone {args.backbone!r}; choose one of {', '.join(BACKBONES)}"
            )
        found["encoder"]["backbone"] = found["rotation"]["backbone"] = args.backbone
    if args.pretrained is not None:
        found["encoder"]["pretrained"] = found["rotation"]["pretrained"] = args.pretrained
    if args.epochs is not None:
        found["optim"]["epochs"] = args.epochs
        found["rotation"]["optim"] = {"epochs": args.epochs}
    if args.batch_size is not None:
        found["optim"]["batch_size"] = args.batch_size
    if args.no_progress or args.json:
        found["run"]["progress"] = False
    return {k: v for k, v in found.items() if v}


def training_config(args: argparse.Namespace) -> TrainingConfig:
    overrides = _overrides(args)
    settings = load_config(Settings, args.config, overrides={"training": overrides})
    if "rotation" in overrides and "optim" in overrides["rotation"]:
        # a flag changes only the epochs: keep the file's (or the default) rotation batch etc.
        base = load_config(Settings, args.config).training.rotation.optim
        epochs = overrides["rotation"]["optim"]["epochs"]
        rotation = settings.training.rotation.model_copy(
            update={"optim": base.model_copy(update={"epochs": epochs})}
        )
        return settings.training.model_copy(update={"rotation": rotation})
    return settings.training


def _check_args(args: argparse.Namespace) -> None:
    if args.epochs is not None and args.epochs < 1:
        raise TrainCommandError(f"--epochs must be at least 1, got {args.epochs}")
    if args.batch_size is not None and args.batch_size < 2:
        raise TrainCommandError(f"--batch-size must be at least 2, got {args.batch_size}")
    if args.watch_min_new < 1:
        raise TrainCommandError(f"--watch-min-new must be at least 1, got {args.watch_min_new}")
    if args.watch_interval_s <= 0:
        raise TrainCommandError("--watch-interval-s must be positive")
    if args.watch and args.from_version:
        raise TrainCommandError("--watch continues from the latest version itself; drop --from")
    if args.from_version is not None and args.pretrained is not None:
        raise TrainCommandError("--from starts from a version's weights; drop --pretrained")
    if args.watch and args.dataset_version:
        raise TrainCommandError("--watch makes its own dataset versions; drop --dataset-version")
    if args.source is not None:
        if not args.source.startswith("s3://"):
            raise TrainCommandError(f"--source takes an s3:// URL, got {args.source!r}")
        if args.watch or args.dataset_version:
            raise TrainCommandError("--source makes one version: drop --watch/--dataset-version")
    if not 0.0 <= args.test_fraction < 1.0:
        raise TrainCommandError(f"--test-fraction must be in [0, 1), got {args.test_fraction}")


def _registry(value: str) -> str | Path:
    if value.startswith(("http://", "https://")):
        return value
    if "://" in value:
        raise TrainCommandError(f"--registry takes a directory or an http(s) URL, got {value!r}")
    return Path(value)


@contextmanager
def _signals(stop: threading.Event, busy: threading.Event) -> Iterator[None]:
    """SIGINT/SIGTERM: stop between polls at once; interrupt a run in progress (its training
    state on disk resumes it). Handlers only in the main thread (Python's rule)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, _frame: FrameType | None) -> None:
        stop.set()
        if busy.is_set():
            raise KeyboardInterrupt

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def _say(text: str) -> None:
    print(f"ssvtp train: {text}", file=sys.stderr, flush=True)


def _train(args: argparse.Namespace) -> int:
    _check_args(args)
    config = training_config(args)
    registry = _registry(args.registry)
    from training.data import build_training_data, check_data_dir, dataset_version
    from training.gate import DEFAULT_TOLERANCE
    from training.pretrained import prepare
    from training.runs import (
        check_continuable,
        check_registry,
        load_parent,
        parent_networks,
        train_version,
    )

    if args.source is not None:
        args.data.mkdir(parents=True, exist_ok=True)  # the shards come from the store
    check_data_dir(args.data)
    check_registry(registry)
    parent, seeded = None, set[str]()
    if args.from_version is not None:  # a wrong version or shape fails before any data work
        parent = load_parent(registry, args.from_version, args.data / "training" / "cache")
        check_continuable(parent.manifest, config)
        seeded = set(parent_networks(parent))
    prepare(config, seeded)  # ImageNet weights missing and unreachable: say so before any data
    runs_root = args.run_dir or args.data / "training" / "runs"
    progress = config.run.progress and sys.stderr.isatty()
    token = os.environ.get("SSVTP_OPERATOR_TOKEN")
    tolerance = DEFAULT_TOLERANCE if args.watch_tolerance is None else args.watch_tolerance
    if args.watch:
        return _watch(args, config, registry, runs_root, tolerance, progress, token)
    if args.source is not None:
        from dataset.s3 import create_s3_version

        manifest, _ = create_s3_version(
            args.source, args.data, test_fraction=args.test_fraction, progress=progress
        )
    else:
        manifest = dataset_version(
            args.data, args.dataset_version, test_fraction=args.test_fraction, progress=progress
        )
    built = build_training_data(config, args.data, manifest)
    start = f"from {parent.manifest.version}" if parent is not None else "from scratch"
    epochs = f"{config.optim.epochs} epochs"
    if config.optim.epochs == 0:
        rotation = config.rotation
        epochs = "0 epochs (the encoders as they start), rotation " + (
            f"{rotation.optim.epochs} epochs" if rotation.enabled else "off"
        )
    _say(
        f"dataset {manifest.id}: {built.train_samples} training samples, {built.val_samples} "
        f"held out (rounds {manifest.splits.test}); {config.encoder.backbone}, {epochs}, {start}"
    )
    try:
        result = train_version(
            config, built, registry, runs_root, parent=parent, gated=False, token=token
        )
    finally:
        built.reader.close()
    published = result.published
    assert published is not None  # not gated: a finished run always publishes
    if parent is not None:
        _say(result.decision.reason)
    if args.json:
        print(published.model_dump_json(indent=2))
    else:
        metrics = ", ".join(f"{k} {v:.3f}" for k, v in sorted(published.metrics.items()))
        print(f"published {published.version} to {args.registry}: {metrics}")
    return 0


def _watch(
    args: argparse.Namespace,
    config: TrainingConfig,
    registry: str | Path,
    runs_root: Path,
    tolerance: float,
    progress: bool,
    token: str | None,
) -> int:
    from training.runs import RunResult
    from training.watch import WatchOptions, watch

    options = WatchOptions(
        data_dir=args.data,
        registry=registry,
        runs_root=runs_root,
        cache=args.data / "training" / "cache",
        min_new=args.watch_min_new,
        interval_s=args.watch_interval_s,
        tolerance=tolerance,
        token=token,
        progress=progress,
        test_fraction=args.test_fraction,
    )
    stop, busy = threading.Event(), threading.Event()

    def log(text: str, result: RunResult | None) -> None:
        _say(text)
        if args.json and result is not None:
            event = {
                "published": result.published.version if result.published else None,
                "decision": vars(result.decision),
                "run_dir": str(result.run_dir),
            }
            print(json.dumps(event), flush=True)

    _say(
        f"watching {args.data / 'shards'} every {args.watch_interval_s:g} s: a new version needs "
        f"{args.watch_min_new} new acknowledged samples and mean top-1 retrieval >= the "
        f"parent's - {tolerance:g} on the new held-out rounds"
    )
    with _signals(stop, busy):
        try:
            watch(config, options, stop, log, busy)
        except KeyboardInterrupt:
            _say("stopped during a run; the same command resumes it from its last state")
            return 0
    _say("stopped")
    return 0
