"""Collector benchmarks on the sim rig: software overhead, robot time, whole-daemon throughput.

1. Software overhead per sample: frames in hand -> acknowledged (record, protobuf encoding, MCAP
   write, zstd chunk, flush, fsync, status publish), simulated motion and rendering excluded,
   fsync shown separately. Baseline (same run): the same bytes per sample written raw to a plain
   file and fsynced: the I/O floor.
2. Robot time per sample under the sim's UR5 timing model (sim clock), as samples per
   robot-minute (acknowledged samples over the robot time of all attempts, rejects included),
   with where the time goes. Ours runs with the controller-latency model of a CB3 (the default,
   ``hardware.sim.timing.CB3``) and of an e-Series. Baselines (same run): ours without latency
   (the ideal arm); ours with CB3 latency but the previous settings (constant creep, 1.2 m/s^2,
   3 mm hover); and the original code's timings as far as they are known (1 s settle before the
   tactile read; ur_rtde's moveL defaults 0.25 m/s and 1.2 m/s^2; 10 mm/s guarded descent; no
   latency), next to the paper's figure (4500 pairs in 7 hours = 10.7 per minute).
3. Wall-clock pairs per second of the whole daemon with real-time pacing off. Baseline (same run):
   the sim's bare render loop (camera + tactile at 20 N, no collector at all).

Usage: .venv/bin/python ops/bench/bench_collector.py [--pairs N] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from collector.daemon import CollectorDaemon, SampleTiming
from hardware.registry import Rig, make_rig
from hardware.sim.world import SimWorld
from schemas.collector import CollectorConfig
from schemas.hardware import SimArmConfig
from schemas.rig import MotionLimits, RigConfig, StampConfig

PAPER_PER_MIN = 4500 / (7 * 60)


def _arm(latency: str) -> dict[str, Any]:
    return {"arm": {"type": "sim", "latency": latency}}


def _percentile(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q))


def _time_arm_methods(rig: Rig) -> dict[str, float]:
    """Accumulate sim-clock seconds per arm method (bench-only instrumentation)."""
    spent: dict[str, float] = defaultdict(float)
    arm = rig.arm
    for name in ("move_to", "descend_until_force", "wait"):
        original: Callable[..., Any] = getattr(arm, name)

        def timed(
            *args: Any, _original: Callable[..., Any] = original, _name: str = name, **kwargs: Any
        ) -> Any:
            before = arm.now_ns()
            try:
                return _original(*args, **kwargs)
            finally:
                spent[_name] += (arm.now_ns() - before) / 1e9

        setattr(arm, name, timed)
    return spent


def run_daemon(
    pairs: int, rig_config: RigConfig, work: Path
) -> tuple[CollectorDaemon, float, dict[str, float]]:
    shutil.rmtree(work, ignore_errors=True)
    config = CollectorConfig(data_dir=work, target_pairs=pairs, auto_reset=True, min_free_bytes=0)
    rig = make_rig(rig_config)
    spent = _time_arm_methods(rig)
    daemon = CollectorDaemon(config, rig)
    started = time.perf_counter()
    assert daemon.run() == 0
    return daemon, time.perf_counter() - started, dict(spent)


def raw_write_floor(samples: int, sample_bytes: int, work: Path) -> list[float]:
    """Write ``sample_bytes`` per sample to a plain file with an fsync each: the floor."""
    payload = os.urandom(sample_bytes)
    times = []
    with (work / "floor.bin").open("wb") as f:
        for _ in range(samples):
            t = time.perf_counter()
            f.write(payload)
            f.flush()
            os.fsync(f.fileno())
            times.append(time.perf_counter() - t)
    return times


def bare_render_rate(pairs: int) -> float:
    world = SimWorld(RigConfig())
    rng = np.random.default_rng(0)
    started = time.perf_counter()
    for _ in range(pairs):
        x, y = rng.uniform(0.05, 0.45, size=2)
        yaw = float(rng.uniform(0, 0.8))
        z = world.pad_height_for_force(float(x), float(y), yaw, 20.0)
        world.tcp = world.tcp.model_copy(update={"x": float(x), "y": float(y), "z": z, "yaw": yaw})
        world.render_tactile()
        world.render_camera()
    return pairs / (time.perf_counter() - started)


def machine() -> str:
    model = next(
        (
            line.split(":", 1)[1].strip()
            for line in Path("/proc/cpuinfo").read_text().splitlines()
            if line.startswith("model name")
        ),
        "unknown CPU",
    )
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    return f"{model}, {os.cpu_count()} cores, load average {load}"


def summarise(timings: list[SampleTiming]) -> dict[str, float]:
    store = [t.store_s * 1e3 for t in timings]
    fsync = [t.fsync_s * 1e3 for t in timings]
    robot = [t.robot_s for t in timings[1:] if t.robot_s > 0]
    return {
        "store_median_ms": statistics.median(store),
        "store_p99_ms": _percentile(store, 99),
        "fsync_median_ms": statistics.median(fsync),
        "fsync_p99_ms": _percentile(fsync, 99),
        "robot_s_median": statistics.median(robot),
        "robot_per_min": 60.0 / statistics.mean(robot),
    }


def robot_rate(pairs: int, rig: RigConfig, work: Path) -> tuple[float, dict[str, float]]:
    """Acknowledged samples per robot-minute (every attempt's robot time counted) and the
    shares of the arm's methods."""
    daemon, _, spent = run_daemon(pairs, rig, work)
    robot = [t.robot_s for t in list(daemon.timings)[1:] if t.robot_s > 0]
    total = sum(spent.values())
    return 60.0 / statistics.mean(robot), {k: round(v / total, 3) for k, v in spent.items()}


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--pairs", type=int, default=300)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="ssvtp-bench-"))

    ours, wall_s, spent = run_daemon(args.pairs, RigConfig(), work / "ours")
    ours_stats = summarise(list(ours.timings))
    n = min(args.pairs, 100)
    e_series, e_share = robot_rate(n, RigConfig.model_validate(_arm("e_series")), work / "e")
    ideal, ideal_share = robot_rate(n, RigConfig.model_validate(_arm("none")), work / "ideal")
    previous_rig = RigConfig(
        arm=SimArmConfig(latency="cb3", descent_law="creep"),
        motion=MotionLimits(travel_accel=1.2),
        stamp=StampConfig(hover_height=0.003),
    )
    previous, previous_share = robot_rate(n, previous_rig, work / "previous")
    baseline_rig = RigConfig(
        arm=SimArmConfig(latency="none"),
        motion=MotionLimits(travel_speed=0.25, travel_accel=1.2, descent_speed=0.01),
        stamp=StampConfig(settle_s=1.0, hover_height=0.003),
    )
    base, _, base_spent = run_daemon(n, baseline_rig, work / "baseline")
    base_stats = summarise(list(base.timings))
    sample_bytes = 256 * 256 + 320 * 240 * 3 + 1200  # images + poses + the /sample record
    floor = raw_write_floor(args.pairs, sample_bytes, work)
    floor_ms = [t * 1e3 for t in floor]
    bare = bare_render_rate(min(args.pairs, 150))
    shutil.rmtree(work, ignore_errors=True)

    total_robot = sum(spent.values())
    result = {
        "machine": machine(),
        "pairs": args.pairs,
        "software_overhead": {
            **{k: round(v, 3) for k, v in ours_stats.items() if "ms" in k},
            "floor_median_ms": round(statistics.median(floor_ms), 3),
            "floor_p99_ms": round(_percentile(floor_ms, 99), 3),
            "ratio_median_vs_floor": round(
                ours_stats["store_median_ms"] / statistics.median(floor_ms), 2
            ),
        },
        "robot_time": {
            "ours_latency": "cb3",
            "ours_s_per_sample": round(ours_stats["robot_s_median"], 3),
            "ours_per_robot_min": round(ours_stats["robot_per_min"], 1),
            "target_per_robot_min": 25.0,
            "ours_e_series_per_robot_min": round(e_series, 1),
            "ours_latency_free_per_robot_min": round(ideal, 1),
            "previous_settings_cb3_per_robot_min": round(previous, 1),
            "ratio_vs_latency_free": round(ours_stats["robot_per_min"] / ideal, 2),
            "ratio_vs_previous_settings": round(ours_stats["robot_per_min"] / previous, 2),
            "baseline_per_robot_min": round(base_stats["robot_per_min"], 1),
            "paper_per_min": round(PAPER_PER_MIN, 1),
            "ratio_vs_baseline": round(
                ours_stats["robot_per_min"] / base_stats["robot_per_min"], 2
            ),
            "ratio_vs_paper": round(ours_stats["robot_per_min"] / PAPER_PER_MIN, 2),
            "share": {k: round(v / total_robot, 3) for k, v in spent.items()},
            "baseline_share": {
                k: round(v / sum(base_spent.values()), 3) for k, v in base_spent.items()
            },
            "e_series_share": e_share,
            "latency_free_share": ideal_share,
            "previous_settings_share": previous_share,
        },
        "throughput": {
            "daemon_pairs_per_s": round(args.pairs / wall_s, 1),
            "bare_render_pairs_per_s": round(bare, 1),
            "ratio_vs_bare_render": round(args.pairs / wall_s / bare, 2),
            "minutes_for_4500": round(4500 / (args.pairs / wall_s) / 60, 2),
        },
    }
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        so, rt, tp = result["software_overhead"], result["robot_time"], result["throughput"]
        print(f"machine: {result['machine']}")
        print(
            f"software overhead per sample: median {so['store_median_ms']} ms, p99 "
            f"{so['store_p99_ms']} ms (fsync median {so['fsync_median_ms']} ms, p99 "
            f"{so['fsync_p99_ms']} ms); raw write+fsync floor median {so['floor_median_ms']} ms;"
            f" ratio {so['ratio_median_vs_floor']}x"
        )
        print(
            f"robot time (CB3 latency): {rt['ours_s_per_sample']} s/sample = "
            f"{rt['ours_per_robot_min']} per robot-minute (target 25); e-Series "
            f"{rt['ours_e_series_per_robot_min']}; latency-free "
            f"{rt['ours_latency_free_per_robot_min']}; previous settings with CB3 latency "
            f"{rt['previous_settings_cb3_per_robot_min']}; original-code timings "
            f"{rt['baseline_per_robot_min']}/min; paper {rt['paper_per_min']}/min; ratio "
            f"{rt['ratio_vs_baseline']}x original, {rt['ratio_vs_paper']}x paper; shares "
            f"{rt['share']}"
        )
        print(
            f"throughput: {tp['daemon_pairs_per_s']} pairs/s ({tp['minutes_for_4500']} min for "
            f"4500); bare sim renders {tp['bare_render_pairs_per_s']} pairs/s; ratio "
            f"{tp['ratio_vs_bare_render']}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
