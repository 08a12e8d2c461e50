"""Contact-localisation heatmap over the whole 50 x 50 cm workspace at 1 cm stride, on the CPU.

What is timed: ``tasks.localize.localization_map`` from a stitched overview and one tactile
frame to the (50, 50) probability map: cutting the 2500 patches, each at 4 rotations (10 000
views), the vision network on all of them in batches, the tactile embedding and the softmax.
Target <= 3 s. Median of ``--repeats`` runs (one for RegNetY-800MF at 4 rotations, which takes
minutes); the map at 1 rotation (what rotation-invariant encoders strictly need) is also shown.

Networks are built from configuration with random weights (weights do not change speed),
published into a temporary registry and loaded with ``tasks.perception.Perception``, as a runner
loads a checkpoint: the ``tiny`` backbone at 96 x 96 and RegNetY-800MF at 128 x 128. The
overview is a real stitched one of the ``dress_seam`` scene at 0.125 mm/px (4000 x 4000 px).

Baselines, measured in the same run on the same overview:
- ``per-window``: the authors' way, each window cut, turned and embedded on its own (batch 1,
  ``Perception.embed_vision_views([view])``), over a 5 x 5 sub-grid and scaled to the full grid;
- ``batched-plain``: our batching with the checkpoint's network as it is (no folding), over a
  10 x 10 sub-grid, scaled; it isolates what folding batch norm and the grayscale stem gives.

Usage: OMP_NUM_THREADS=1 .venv/bin/python ops/bench/bench_localize.py [--repeats 3]
       [--models tiny,regnet_y_800mf] [--threads 1] [--json]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import numpy.typing as npt  # noqa: E402
import torch  # noqa: E402
from machine import cpu_model  # noqa: E402
from random_checkpoint import random_perception  # noqa: E402

from tasks.localize import localization_map, patch_grid, patch_views  # noqa: E402
from tasks.overview import Overview, capture_rig_overview  # noqa: E402
from tasks.perception import Perception  # noqa: E402
from tasks.scene import make_scene_rig  # noqa: E402
from tasks.touch import press  # noqa: E402

U8 = npt.NDArray[np.uint8]
TARGET_S = 3.0
REGION = (0.0, 0.5, 0.0, 0.5)  # the patch grid: the whole workspace
STRIDE_M = 0.01
MODELS = (("tiny", 96), ("regnet_y_800mf", 128))


def load_perception(root: Path, backbone: str, size: int) -> Perception:
    return random_perception(root, backbone, size, with_rotation=False)


def scene() -> tuple[Overview, U8, float, float]:
    """A stitched overview of the dress-seam scene (half a footprint beyond the grid) and one
    tactile press on it; returns the overview, the frame, its scale and the capture's wall s."""
    with make_scene_rig("dress_seam", 1_000_000) as rig:
        started = time.perf_counter()
        overview = capture_rig_overview(rig, (-0.008, 0.508, -0.008, 0.508), 0.125)
        capture_s = time.perf_counter() - started
        touch = press(rig, 0.25, 0.25, 0.3)
    return overview, touch.tactile.image, touch.tactile.mm_per_px, capture_s


def time_ours(
    perception: Perception, overview: Overview, tactile: U8, mm: float, rotations: int, n: int
) -> float:
    times = []
    for _ in range(n):
        started = time.perf_counter()
        lmap = localization_map(perception, overview, tactile, mm, STRIDE_M, rotations, 0.1, REGION)
        times.append(time.perf_counter() - started)
        assert lmap.shape == (50, 50)
    return statistics.median(times)


def _sub_region(cells: int) -> tuple[float, float, float, float]:
    """A ``cells`` x ``cells`` block of the grid's cells in the middle of the workspace."""
    half = cells * STRIDE_M / 2
    return (0.25 - half, 0.25 + half, 0.25 - half, 0.25 + half)


def time_per_window(
    perception: Perception, overview: Overview, rotations: int, cells: int
) -> float:
    """The authors' loop: each window cut, turned and embedded alone; scaled to the full grid."""
    centres = patch_grid(_sub_region(cells), STRIDE_M).reshape(-1, 2)
    side = perception.field_mm / 1000.0 * math.sqrt(2.0) + 4 * overview.pitch_m
    started = time.perf_counter()
    for x, y in centres:
        crop = overview.crop(float(x), float(y), side)
        for r in range(rotations):
            view = perception.vision_view(crop, overview.mm_per_px, 360.0 * r / rotations)
            perception.embed_vision_views([view])
    elapsed = time.perf_counter() - started
    return elapsed * 2500 / len(centres)


def time_batched_plain(
    perception: Perception, overview: Overview, rotations: int, cells: int
) -> float:
    """Our batching through the checkpoint's network as it is; scaled to the full grid."""
    centres = patch_grid(_sub_region(cells), STRIDE_M)
    started = time.perf_counter()
    views, _ = patch_views(perception, overview, centres, rotations)
    for i in range(0, len(views), 512):
        perception.embed_vision_views(list(views[i : i + 512]))
    elapsed = time.perf_counter() - started
    return elapsed * 2500 / (cells * cells)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--models", default="tiny,regnet_y_800mf", help="backbones to run")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    wanted = set(args.models.split(","))
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(1)
    overview, tactile, mm, capture_s = scene()
    rows: list[dict[str, float | int | str]] = []
    with tempfile.TemporaryDirectory() as tmp:
        for backbone, size in [m for m in MODELS if m[0] in wanted]:
            perception = load_perception(Path(tmp), backbone, size)
            heavy = backbone != "tiny"
            r4 = time_ours(perception, overview, tactile, mm, 4, 1 if heavy else args.repeats)
            r1 = time_ours(perception, overview, tactile, mm, 1, 1 if heavy else args.repeats)
            window = time_per_window(perception, overview, 4, 3 if heavy else 5)
            plain = time_batched_plain(perception, overview, 4, 4 if heavy else 10)
            rows.append(
                {
                    "model": f"{backbone}@{size}",
                    "ours_s_4_rotations": round(r4, 2),
                    "ours_s_1_rotation": round(r1, 2),
                    "target_s": TARGET_S,
                    "ours_over_target": round(r4 / TARGET_S, 2),
                    "baseline_per_window_s": round(window, 2),
                    "speedup_vs_per_window": round(window / r4, 2),
                    "baseline_batched_plain_s": round(plain, 2),
                    "speedup_vs_batched_plain": round(plain / r4, 2),
                }
            )
    result = {
        "machine": cpu_model(),
        "threads": torch.get_num_threads(),
        "overview_px": list(overview.image.shape),
        "overview_capture_wall_s": round(capture_s, 2),
        "overview_capture_robot_s": round(overview.robot_s, 1),
        "models": rows,
    }
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        for key, value in result.items():
            if key != "models":
                print(f"{key}: {value}")
        for row in rows:
            print(" ".join(f"{k}={v}" for k, v in row.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
