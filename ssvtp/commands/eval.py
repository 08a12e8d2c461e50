"""``ssvtp eval``: the paper's experiments on the sim rig with one checkpoint.

Tables I-III (anomaly detection, feature search, edge following: SSVTP against the paper's
baselines, ``--trials`` trials per cell with varied starts), Table IV (towel classification) and
contact localisation (top-1/top-5 patch hits, median error, heatmaps). With ``--data`` (the data
directory holding the checkpoint's dataset version) SSVTP also runs with thresholds calibrated
on the checkpoint's held-out rounds (:mod:`tasks.calibration`). Writes ``report.md``,
``report.json`` and ``figures/`` to ``--out``. ``--only I,IV`` runs those parts alone (Tables
``I``-``IV``, ``localisation``) on the scene seeds a full run gives them. ``--quick`` is a smoke
run: one trial per cell and a handful of passive queries.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ssvtp.commands.task import TaskCommandError, registry_arg

if TYPE_CHECKING:  # tasks.evaluate brings torch: imported when the command runs
    from tasks.evaluate import Part


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "eval",
        help="run the paper's experiments on the sim rig and write the tables and figures",
        description="Run Tables I-IV and contact localisation on the sim rig with one checkpoint.",
    )
    p.add_argument("--checkpoint", default="latest", help="checkpoint version or 'latest'")
    p.add_argument(
        "--registry", help="registry directory or http(s) URL (default DATA/checkpoints)"
    )
    p.add_argument(
        "--data",
        type=Path,
        help="data directory with the checkpoint's dataset version: adds calibrated thresholds",
    )
    p.add_argument("--cache", type=Path, help="checkpoint cache (default ~/.cache/ssvtp)")
    p.add_argument("--trials", type=int, default=10, help="trials per cell (paper: 10)")
    p.add_argument("--seed", type=int, default=0, help="offset of the evaluation scene seeds")
    p.add_argument("--out", type=Path, default=Path("eval"), help="output directory")
    p.add_argument(
        "--only",
        metavar="PARTS",
        help="comma-separated parts to run, of I, II, III, IV, localisation (default: all); "
        "each on the scene seeds a full run gives it",
    )
    p.add_argument("--quick", action="store_true", help="a small smoke run (what tests use)")
    p.add_argument("--no-figures", action="store_true", help="skip trajectory figures")
    p.set_defaults(handler=_eval)


def _parts(text: str | None) -> tuple[Part, ...]:
    """``--only``'s parts, checked against the ones there are (case as written in the paper)."""
    from tasks.evaluate import PARTS

    if text is None:
        return PARTS
    names = [name.strip() for name in text.split(",") if name.strip()]
    unknown = [name for name in names if name not in PARTS]
    if unknown or not names:
        raise TaskCommandError(
            f"--only takes a comma-separated list of {', '.join(PARTS)}; got {text!r}"
        )
    return tuple(part for part in PARTS if part in names)


def _eval(args: argparse.Namespace) -> int:
    from tasks.calibration import calibrate
    from tasks.evaluate import EvalOptions, render_markdown, run_evaluation
    from tasks.perception import Perception

    parts = _parts(args.only)
    if args.trials < 1:
        raise TaskCommandError(f"--trials must be >= 1, got {args.trials}")
    if args.seed < 0:
        raise TaskCommandError(f"--seed must be >= 0, got {args.seed}")
    if args.data is not None and not args.data.is_dir():
        raise TaskCommandError(f"the data directory {args.data} does not exist")
    if args.registry is None:
        args.data = args.data or Path("data")
    registry = registry_arg(args)
    perception = Perception.from_registry(registry, args.checkpoint, args.cache)
    if args.quick:
        options = EvalOptions.quick_run(seed=args.seed, parts=parts)
    else:
        options = EvalOptions(
            trials=args.trials, seed=args.seed, figures=not args.no_figures, parts=parts
        )
    calibration = None
    if args.data is not None and (args.data / "datasets").is_dir():
        calibration = calibrate(perception, args.data)
        print(f"ssvtp eval: calibrated thresholds: {calibration.summary()}", file=sys.stderr)
    print(
        f"ssvtp eval: checkpoint {perception.version} "
        f"({perception.checkpoint.manifest.model.backbone}), "
        f"{options.trials} trial(s) per cell, {', '.join(options.parts)} -> {args.out}",
        file=sys.stderr,
    )
    report = run_evaluation(
        perception,
        args.out,
        options,
        calibration=calibration,
        progress=lambda line: print(f"ssvtp eval: {line}", file=sys.stderr, flush=True),
    )
    print(render_markdown(report))
    print(f"ssvtp eval: wrote {args.out / 'report.md'} and {args.out / 'report.json'}")
    return 0
