"""``ssvtp sim ...``: look at what the simulated rig renders."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser("sim", help="inspect the simulated rig")
    sim_sub = parser.add_subparsers(dest="sim_command", metavar="SIM_COMMAND", required=True)

    preview = sim_sub.add_parser(
        "preview", help="a labelled contact sheet of camera/tactile pairs for every feature kind"
    )
    preview.add_argument("--out", type=Path, default=Path("sim_preview.png"), help="PNG to write")
    preview.add_argument("--seed", type=int, default=0, help="same seed, same bytes")
    preview.add_argument("--json", action="store_true", help="print what was written as JSON")
    preview.set_defaults(handler=_preview)

    realism = sim_sub.add_parser(
        "realism",
        help="compare the simulated DIGIT against real frames (background, sphere press, pixel "
        "noise, gel blur, texture contrast)",
    )
    realism.add_argument(
        "--real-data",
        type=Path,
        default=Path("../shared/data/digit"),
        help="folder with the real DIGIT frames (see its SOURCES.md)",
    )
    realism.add_argument("--json", action="store_true")
    realism.set_defaults(handler=_realism)


def _preview(args: argparse.Namespace) -> int:
    from hardware.sim.preview import write_contact_sheet

    result = write_contact_sheet(args.out, seed=args.seed)
    if args.json:
        print(json.dumps(result))
    else:
        print(f"wrote {args.out} ({result['pairs']} pairs, seed {args.seed})")
    return 0


def _realism(args: argparse.Namespace) -> int:
    from hardware.sim.realism import realism_report

    report = realism_report(args.real_data)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        for line in report["summary"]:
            print(line)
    return 0 if report["passed"] else 1
