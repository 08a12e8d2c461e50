"""``ssvtp task NAME``: one run of one task with a fetched checkpoint, its figure and a summary.

NAME is anomaly, search, follow (the sliding tasks: :mod:`tasks.anomaly`, :mod:`tasks.search`,
:mod:`tasks.follow`), localize or classify (:mod:`tasks.localize`, :mod:`tasks.classify`). The
rig is the configured one (``--config``; the sim by default) with its sim scene set to
``--scene`` at ``--seed`` (default: each task's paper scene, an evaluation seed). On the sim
the trial's setup (start, path, capture point) comes from :mod:`tasks.sim_setups`
(``--trial`` varies it); on a real rig the operator gives it with ``--setup FILE`` (a JSON
:class:`tasks.sliding.TaskSetup`).

Checkpoints: ``--checkpoint VERSION|latest`` from ``--registry`` (a directory or an http(s) URL;
default ``DATA/checkpoints``, the registry ``ssvtp collect`` and ``ssvtp serve`` expose for
``--data DATA``). The baselines that use no learned network (``image_diff``, ``ellipse``) load
none. Everything goes to ``--out`` (default
``DATA/tasks/<task>-<scene>-s<seed>-t<trial>-<method>``): the figure and ``report.json`` (the
:class:`tasks.results.TaskResult`).
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from schemas.errors import SsvtpError

if TYPE_CHECKING:
    from tasks.perception import Perception
    from tasks.results import TaskResult

TASKS: tuple[str, ...] = ("anomaly", "search", "follow", "localize", "classify")
DEFAULT_SCENES: dict[str, str] = {
    "anomaly": "knot_3mm",
    "search": "zipper_towels",
    "follow": "s_cable",
    "localize": "blouse_button",
    "classify": "towels",
}
METHODS: dict[str, tuple[str, ...]] = {
    "anomaly": ("ssvtp", "image_diff"),
    "search": ("ssvtp", "anomaly"),
    "follow": ("ssvtp", "ellipse"),
    "localize": ("ssvtp",),
    "classify": ("ssvtp",),
}
NO_CHECKPOINT_METHODS = ("image_diff", "ellipse")
PASSIVE_RUNNERS: dict[str, str] = {
    "localize": "tasks.localize:run_localize",
    "classify": "tasks.classify:run_classify",
}


class TaskCommandError(SsvtpError):
    """A mistake in the command line or a task this build cannot run; the message says which."""


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "task",
        help="run one task (anomaly, search, follow, localize, classify) with a checkpoint",
        description="Run one task with a fetched checkpoint on the configured rig (the sim by "
        "default): writes the figure and report.json and prints a summary.",
    )
    p.add_argument("name", metavar="NAME", help=f"the task: {', '.join(TASKS)}")
    p.add_argument("--checkpoint", default="latest", help="checkpoint version or 'latest'")
    p.add_argument(
        "--registry", help="registry directory or http(s) URL (default DATA/checkpoints)"
    )
    p.add_argument("--data", type=Path, default=Path("data"), help="data directory")
    p.add_argument("--cache", type=Path, help="checkpoint cache (default ~/.cache/ssvtp)")
    p.add_argument("--scene", help="sim scene preset (default: the task's paper scene)")
    p.add_argument("--seed", type=int, help="sim scene seed (default: the first evaluation seed)")
    p.add_argument("--trial", type=int, default=0, help="trial index: varies the start")
    p.add_argument("--method", default="ssvtp", help="ssvtp or the task's baseline")
    p.add_argument("--setup", type=Path, help="a TaskSetup JSON file (a real rig needs one)")
    p.add_argument("--config", type=Path, help="TOML file; its [rig] table is used")
    p.add_argument("--out", type=Path, help="output directory")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(handler=_task)


def _check(args: argparse.Namespace) -> None:
    from schemas.sim import SCENE_PRESETS

    if args.name not in TASKS:
        raise TaskCommandError(f"unknown task {args.name!r}; choose one of {', '.join(TASKS)}")
    if args.method not in METHODS[args.name]:
        raise TaskCommandError(
            f"unknown method {args.method!r} for {args.name}; "
            f"choose one of {', '.join(METHODS[args.name])}"
        )
    if args.scene is not None and args.scene not in SCENE_PRESETS:
        raise TaskCommandError(
            f"unknown scene preset {args.scene!r}; known: {', '.join(SCENE_PRESETS)}"
        )
    if args.seed is not None and args.seed < 0:
        raise TaskCommandError(f"--seed must be >= 0, got {args.seed}")
    if args.trial < 0:
        raise TaskCommandError(f"--trial must be >= 0, got {args.trial}")
    if args.setup is not None and args.name in PASSIVE_RUNNERS:
        raise TaskCommandError(f"--setup is for the sliding tasks, not {args.name}")


def registry_arg(args: argparse.Namespace) -> str | Path:
    value: str | None = args.registry
    if value is None:
        path = Path(args.data) / "checkpoints"
        if not path.is_dir():
            raise TaskCommandError(
                f"no checkpoint registry at {path}; pass --registry DIR_OR_URL (where "
                f"ssvtp train published)"
            )
        return path
    if value.startswith(("http://", "https://")):
        return str(value)
    if "://" in value:
        raise TaskCommandError(f"--registry takes a directory or an http(s) URL, got {value!r}")
    if not Path(value).is_dir():
        raise TaskCommandError(f"no checkpoint registry at {value}")
    return Path(value)


def _perception(args: argparse.Namespace) -> Perception | None:
    if args.method in NO_CHECKPOINT_METHODS:
        return None
    from tasks.perception import Perception

    try:
        return Perception.from_registry(registry_arg(args), args.checkpoint, args.cache)
    except OSError as err:
        raise TaskCommandError(f"could not load checkpoint {args.checkpoint}: {err}") from err


def _passive_runner(name: str) -> Any:
    module_name, _, attr = PASSIVE_RUNNERS[name].partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as err:
        raise TaskCommandError(
            f"ssvtp task {name} is not available in this build ({module_name} is missing)"
        ) from err
    runner = getattr(module, attr, None)
    if runner is None:
        raise TaskCommandError(
            f"ssvtp task {name} is not available in this build ({module_name}.{attr} is missing)"
        )
    return runner


def _load_setup(path: Path) -> Any:
    from pydantic import ValidationError

    from tasks.sliding import TaskSetup

    try:
        return TaskSetup.model_validate_json(path.read_bytes())
    except OSError as err:
        raise TaskCommandError(f"cannot read the setup file {path}: {err}") from err
    except ValidationError as err:
        first = err.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "(top level)"
        raise TaskCommandError(f"setup file {path}: {where}: {first['msg']}") from err


def _run(args: argparse.Namespace, out: Path) -> TaskResult:
    from schemas.config import Settings, load_config
    from tasks.scene import EVAL_SEED_BASE, make_scene_rig

    settings = load_config(Settings, args.config)
    preset = args.scene or DEFAULT_SCENES[args.name]
    seed = EVAL_SEED_BASE if args.seed is None else args.seed
    setup = _load_setup(args.setup) if args.setup is not None else None
    if setup is not None and setup.task != args.name:
        raise TaskCommandError(f"setup file {args.setup} is for {setup.task}, not {args.name}")
    perception = _perception(args)
    rig = make_scene_rig(preset, seed, settings.rig)
    if args.name in PASSIVE_RUNNERS:
        runner = _passive_runner(args.name)
        if perception is None:  # pragma: no cover - passive tasks have only the ssvtp method
            raise TaskCommandError(f"{args.name} needs a checkpoint")
        result: TaskResult = runner(perception, rig, seed=seed, out_dir=out)
        return result
    if args.name == "anomaly":
        from tasks.anomaly import run_anomaly

        return run_anomaly(
            perception, rig, setup, trial=args.trial, method=args.method, out_dir=out
        )
    if args.name == "search":
        from tasks.search import run_search

        if perception is None:  # pragma: no cover - both search methods load a checkpoint
            raise TaskCommandError("search needs a checkpoint")
        return run_search(perception, rig, setup, trial=args.trial, method=args.method, out_dir=out)
    from tasks.follow import run_follow

    return run_follow(perception, rig, setup, trial=args.trial, method=args.method, out_dir=out)


def summary(result: TaskResult) -> str:
    """One line a person reads: what ran, the outcome and where it stopped."""
    head = f"{result.task} {result.method} on {result.preset} seed {result.seed}"
    trial = result.details.get("trial")
    if trial is not None:
        head += f" trial {trial}"
    if result.score is not None and result.task == "follow":
        outcome = f"{100 * result.score:.1f} % of the feature followed"
    elif result.success is not None:
        outcome = "success" if result.success else "failure"
    elif result.score is not None:
        outcome = f"score {result.score:.3f}"
    else:
        outcome = "done (no ground truth to score)"
    parts = [f"{head}: {outcome}"]
    if result.readings:
        reason = result.details.get("stop_reason")
        parts.append(
            f"{result.readings} readings, {result.duration_s:.1f} s robot time"
            + (f", stopped by {reason}" if reason else "")
        )
    if result.stopped_at is not None:
        parts.append(f"at ({result.stopped_at[0]:.4f}, {result.stopped_at[1]:.4f}) m")
    return "; ".join(parts)


def _task(args: argparse.Namespace) -> int:
    _check(args)
    preset = args.scene or DEFAULT_SCENES[args.name]
    from tasks.scene import EVAL_SEED_BASE

    seed = EVAL_SEED_BASE if args.seed is None else args.seed
    out: Path = args.out or (
        args.data / "tasks" / f"{args.name}-{preset}-s{seed}-t{args.trial}-{args.method}"
    )
    result = _run(args, out)
    out.mkdir(parents=True, exist_ok=True)
    report = out / "report.json"
    report.write_text(result.model_dump_json(indent=2) + "\n")
    if args.json:
        print(json.dumps({**result.model_dump(mode="json"), "report": str(report)}, indent=2))
        return 0
    print(summary(result))
    if result.figure:
        print(f"figure: {result.figure}")
    print(f"report: {report}")
    sys.stdout.flush()
    return 0
