"""Sim rendering throughput: camera + tactile pairs per second on one core.

A pair = one camera render (256 x 256 at 0.125 mm/px) + one tactile render at 20 N including the
force solve (surface sampling under the pad, pad height by bisection + Newton, gel optics, noise),
at random poses on the "random" collection preset. Stage shares come from timers in the renderers.

Baseline, measured in the same run: the same renders with the surface evaluated naively - every
object on every pixel (no bbox culling) - and the pad height found by plain bisection at full
resolution (40 iterations). Images are identical; only the work differs.

Usage: OMP_NUM_THREADS=1 .venv/bin/python ops/bench/bench_sim.py [--pairs N] [--json]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from machine import cpu_model  # noqa: E402

from hardware.sim.camera import render_camera  # noqa: E402
from hardware.sim.tactile import render_tactile, sample_patch  # noqa: E402
from hardware.sim.world import SimWorld  # noqa: E402
from schemas.rig import RigConfig  # noqa: E402
from schemas.sim import SceneConfig, SimConfig  # noqa: E402


def _bisect(patch, force: float) -> float:  # type: ignore[no-untyped-def]
    lo, hi = patch.top - 0.02, patch.top
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if patch.force_at(mid) > force:
            lo = mid
        else:
            hi = mid
    return float(0.5 * (lo + hi))


def run(n_pairs: int, naive: bool) -> dict[str, float]:
    world = SimWorld(RigConfig(sim=SimConfig(scene=SceneConfig(preset="random", seed=11))))
    rng = np.random.default_rng(0)
    timings: dict[str, float] = {}
    poses = rng.uniform(0.05, 0.45, (n_pairs, 2))
    yaws = rng.uniform(-0.8, 0.8, n_pairs)
    t_start = time.perf_counter()
    for (x, y), yaw in zip(poses, yaws, strict=True):
        x, y, yaw = float(x), float(y), float(yaw)
        noise = world._noise_window(world.round.camera_noise, 256, 256)
        render_camera(world.surface, x, y, yaw, world.round.camera, noise, not naive, timings)
        t0 = time.perf_counter()
        patch = sample_patch(world.surface, x, y, yaw, cull=not naive)
        t1 = time.perf_counter()
        z = _bisect(patch, 20.0) if naive else patch.solve_height(20.0)
        t2 = time.perf_counter()
        timings["surface sampling"] = timings.get("surface sampling", 0.0) + (t1 - t0)
        timings["tactile contact solve"] = timings.get("tactile contact solve", 0.0) + (t2 - t1)
        tnoise = world._noise_window(world.round.tactile_noise, 320, 240)
        sigma = world.sim.nuisance.tactile_noise_sigma
        _, force = render_tactile(patch, z, world.round.tactile_background, tnoise, sigma, timings)
        assert abs(force - 20.0) < 1.0
    total = time.perf_counter() - t_start
    out = {"pairs_per_s": n_pairs / total, "seconds": total}
    for k, v in timings.items():
        out[f"share {k}"] = v / total
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=200)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover
        pass
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    run(10, naive=False)  # warm caches (grids, basis, imports)
    fast = run(args.pairs, naive=False)
    base = run(max(20, args.pairs // 4), naive=True)
    result = {
        "cpu": cpu_model(),
        "optimised": fast,
        "baseline_naive": base,
        "speedup": fast["pairs_per_s"] / base["pairs_per_s"],
        "target_pairs_per_s": 50.0,
    }
    if args.json:
        print(json.dumps(result, indent=2))
        return
    print(f"CPU: {result['cpu']} (one core)")
    for name in ("optimised", "baseline_naive"):
        r = result[name]
        assert isinstance(r, dict)
        shares = ", ".join(f"{k[6:]} {v:.0%}" for k, v in r.items() if k.startswith("share"))
        print(f"{name}: {r['pairs_per_s']:.1f} pairs/s ({shares})")
    print(f"speedup vs baseline: {result['speedup']:.2f}x (target >= 50 pairs/s)")


if __name__ == "__main__":
    main()
