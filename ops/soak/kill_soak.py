"""Long kill soak of the collector on the sim rig: hundreds of SIGKILLs, then verify the shards.

    .venv/bin/python ops/soak/kill_soak.py --kills 500 [--target N] [--keep DIR] [--json]

Exits 0 only when nothing acknowledged was lost or duplicated and every shard is finished and
readable. Results go into BENCHMARKS.md ("Kill soak").
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

from collector.soak import run_kill_soak

CONFIG = """
[collector]
data_dir = "{data}"
target_pairs = {target}
seed = 7
auto_reset = true
samples_per_shard = 25
min_free_bytes = 0

[collector.grid]
region = [0.0, 0.25, 0.0, 0.25]

[collector.http]
port = 0
"""


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--kills", type=int, default=500)
    parser.add_argument(
        "--target",
        type=int,
        help="pairs to collect in all (default: 30 per kill, so every "
        "kill lands before the target is reached)",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--final-timeout",
        type=float,
        default=1800.0,
        help="seconds the last run may take to collect to the target (more on a busy machine)",
    )
    parser.add_argument("--keep", type=Path, help="work here instead of a temporary directory")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    work = args.keep or Path(tempfile.mkdtemp(prefix="ssvtp-soak-"))
    work.mkdir(parents=True, exist_ok=True)
    data = work / "data"
    config = work / "collector.toml"
    target = args.target or 30 * args.kills
    config.write_text(CONFIG.format(data=data, target=target))
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
    import machine  # the bench scripts' one description of the machine

    at_start = machine.describe()
    report = run_kill_soak(
        config, data, kills=args.kills, seed=args.seed, final_timeout_s=args.final_timeout
    )
    load_at_end = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    if args.json:
        print(
            json.dumps(
                {
                    "kills": report.kills,
                    "kills_mid_collection": report.kills_mid_collection,
                    "left_unfinished": report.left_unfinished,
                    "repairs": report.repairs,
                    "acknowledged_reported": len(report.acknowledged_reported),
                    "stored": len(report.stored),
                    "shards": report.shards,
                    "lost": len(report.lost),
                    "duplicates": report.duplicates,
                    "unfinished_left": report.unfinished_left,
                    "unreadable": report.unreadable,
                    "final_exit": report.final_exit,
                    "seconds": round(report.seconds, 1),
                    "early_finish": report.early_finish,
                    "target": target,
                    "machine_at_start": at_start,
                    "load_average_at_end": load_at_end,
                    "ok": report.ok,
                },
                indent=2,
            )
        )
    else:
        print(f"machine: {at_start}; load average at the end {load_at_end}")
        print(report.summary())
        for problem in report.unreadable:
            print("  problem:", problem)
    return 0 if report.ok else 1


if __name__ == "__main__":
    sys.exit(main())
