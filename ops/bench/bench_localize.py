"""Contact-localisation heatmap over the whole 50 x 50 cm workspace at 1 cm stride, on the CPU.

What is timed: ``tasks.localize.localization_map`` from a stitched overview and one tactile
frame to the (50, 50) probability map at 4 rotations: ours is the dense path (the vision trunk
once per quarter turn over the overview, tile by tile, each window's cells pooled:
``tasks.dense_patches``), in float32 and, where the CPU has bf16 units, bfloat16; the map at
1 rotation is also shown. Target <= 3 s. Median of ``--repeats`` runs (one for RegNetY-800MF).
Baseline in the same run: the exact path (``patches="exact"``: the 10 000 windows cut, turned
and embedded in batches through the folded encoder), over a sub-grid and scaled to the full one.
Also shown, where the time of the dense path goes (trunk, calibration windows, pooling).

Networks are built from configuration with random weights (weights do not change speed),
published into a temporary registry and loaded with ``tasks.perception.Perception``, as a runner
loads a checkpoint: the ``tiny`` backbone at 96 x 96 and RegNetY-800MF at 128 x 128. The
overview is a real stitched one of the ``dress_seam`` scene at 0.125 mm/px (4000 x 4000 px).

Further baselines, measured in the same run on the same overview:
- ``per-window``: the authors' way, each window cut, turned and embedded on its own (batch 1,
  ``Perception.embed_vision_views([view])``), over a 5 x 5 sub-grid and scaled to the full grid;
- ``batched-plain``: our batching with the checkpoint's network as it is (no folding), over a
  10 x 10 sub-grid, scaled; it isolates what folding batch norm and the grayscale stem gives.

``--agreement``: per-window embeddings of both paths on the same 20 x 20 cm of the overview at
4 rotations (1600 windows): the distribution of cos(dense, exact) per window, next to the
cosine between the exact embeddings of different windows (how alike any two windows already
are) and the cosine after removing the mean embedding (what is left of each window's own
direction). ``--checkpoint REGISTRY``: that checkpoint (random weights otherwise) for the
agreement, and localisation scored both ways on the evaluation scenes
(``tasks.localize.evaluate_localization``, ``--queries`` queries).

Usage: OMP_NUM_THREADS=1 .venv/bin/python ops/bench/bench_localize.py [--repeats 3]
       [--models tiny,regnet_y_800mf] [--threads 1] [--agreement] [--checkpoint REGISTRY]
       [--queries 50] [--json]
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

from tasks.dense_patches import dense_patch_embeddings, split_encoder  # noqa: E402
from tasks.localize import (  # noqa: E402
    PatchMethod,
    embed_patches,
    evaluate_localization,
    localization_map,
    network_scale,
    patch_grid,
    patch_views,
)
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


def time_map(
    perception: Perception,
    overview: Overview,
    tactile: U8,
    mm: float,
    rotations: int,
    n: int,
    method: PatchMethod = "dense",
    bfloat16: bool = False,
    region: tuple[float, float, float, float] = REGION,
) -> float:
    """Median seconds of the whole map; a sub-``region`` is scaled to the full 2500 patches."""
    times = []
    for _ in range(n):
        started = time.perf_counter()
        lmap = localization_map(
            perception, overview, tactile, mm, STRIDE_M, rotations, 0.1, region,
            method=method, bfloat16=bfloat16, background=tactile,  # timing only: any frame
        )  # fmt: skip
        times.append(time.perf_counter() - started)
        assert lmap.method == method, f"{method} path not taken"
    h, w = lmap.shape
    return statistics.median(times) * 2500 / (h * w)


def dense_stages(perception: Perception, overview: Overview, bfloat16: bool) -> dict[str, float]:
    """Where the dense path's time goes at 4 rotations (profiled by stage, seconds)."""
    split = split_encoder(perception)
    assert split is not None
    scaled = network_scale(perception, overview)
    centres = patch_grid(REGION, STRIDE_M)
    spent: dict[str, float] = {"trunk": 0.0}
    original = split.cells

    def timed(x: torch.Tensor) -> torch.Tensor:
        started = time.perf_counter()
        out = original(x)
        spent["trunk"] += time.perf_counter() - started
        return out

    split.cells = timed  # type: ignore[method-assign]
    try:
        started = time.perf_counter()
        dense_patch_embeddings(perception, scaled, centres, 4, split, bfloat16)
        total = time.perf_counter() - started
    finally:
        del split.cells
    return {"total_s": round(total, 2), "trunk_s": round(spent["trunk"], 2),
            "rest_s": round(total - spent["trunk"], 2)}  # fmt: skip


def agreement(perception: Perception, overview: Overview, bfloat16: bool) -> dict[str, float]:
    """Per-window cos(dense, exact) on 20 x 20 cm at 4 rotations, beside how alike the exact
    embeddings of different windows are."""
    centres = patch_grid((0.15, 0.35, 0.15, 0.35), STRIDE_M)
    exact, _ = embed_patches(perception, overview, centres, 4, "exact")
    dense, how = embed_patches(perception, overview, centres, 4, "dense", bfloat16)
    assert how == "dense"
    e = exact.reshape(-1, exact.shape[-1])
    d = dense.reshape(-1, dense.shape[-1])
    cos = (e * d).sum(axis=1)
    pairs = (e @ e.T)[~np.eye(len(e), dtype=bool)]
    mean = e.mean(axis=0)
    ce, cd = e - mean, d - mean
    centred = (ce * cd).sum(1) / np.linalg.norm(ce, axis=1) / np.linalg.norm(cd, axis=1)
    q = np.percentile
    return {
        "windows": len(e),
        "cos_median": round(float(np.median(cos)), 4),
        "cos_p5": round(float(q(cos, 5)), 4),
        "cos_p25": round(float(q(cos, 25)), 4),
        "cos_min": round(float(cos.min()), 4),
        "other_windows_cos_median": round(float(np.median(pairs)), 4),
        "other_windows_cos_p5": round(float(q(pairs, 5)), 4),
        "centred_cos_median": round(float(np.median(centred)), 4),
        "centred_cos_p5": round(float(q(centred, 5)), 4),
    }


def localisation(perception: Perception, queries: int) -> dict[str, dict[str, float]]:
    """The evaluation harness's localisation, scored with each way of making the patches."""
    out: dict[str, dict[str, float]] = {}
    methods: tuple[PatchMethod, ...] = ("exact", "dense")
    for method in methods:
        started = time.perf_counter()
        ev = evaluate_localization(perception, n_queries=queries, method=method)
        out[method] = {
            "top1": ev.top1, "top5": ev.top5, "median_error_cm": round(ev.median_error_cm, 2),
            "chance_top1": round(ev.chance_top1, 4),
            "wall_s": round(time.perf_counter() - started, 1),
        }  # fmt: skip
    return out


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
    parser.add_argument("--agreement", action="store_true", help="dense vs exact embeddings")
    parser.add_argument("--checkpoint", help="registry of a trained checkpoint (tiny at 96)")
    parser.add_argument("--queries", type=int, default=50, help="localisation queries")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    wanted = set(args.models.split(","))
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(1)
    overview, tactile, mm, capture_s = scene()
    bf16 = bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    rows: list[dict[str, object]] = []
    with tempfile.TemporaryDirectory() as tmp:
        for backbone, size in [m for m in MODELS if m[0] in wanted]:
            perception = load_perception(Path(tmp), backbone, size)
            heavy = backbone != "tiny"
            n = 1 if heavy else args.repeats
            dense4 = time_map(perception, overview, tactile, mm, 4, n)
            dense1 = time_map(perception, overview, tactile, mm, 1, n)
            row: dict[str, object] = {
                "model": f"{backbone}@{size}",
                "dense_s_4_rotations": round(dense4, 2),
                "dense_s_1_rotation": round(dense1, 2),
            }
            best = dense4
            if bf16:
                dense4_bf = time_map(perception, overview, tactile, mm, 4, n, bfloat16=True)
                row["dense_bf16_s_4_rotations"] = round(dense4_bf, 2)
                row["dense_bf16_s_1_rotation"] = round(
                    time_map(perception, overview, tactile, mm, 1, n, bfloat16=True), 2
                )
                best = min(best, dense4_bf)
            sub = _sub_region(10 if heavy else 50)
            exact = time_map(perception, overview, tactile, mm, 4, 1, "exact", region=sub)
            window = time_per_window(perception, overview, 4, 3 if heavy else 5)
            plain = time_batched_plain(perception, overview, 4, 4 if heavy else 10)
            row.update({
                "target_s": TARGET_S,
                "best_over_target": round(best / TARGET_S, 2),
                "baseline_exact_batched_s": round(exact, 2),
                "speedup_dense_vs_exact": round(exact / dense4, 2),
                "speedup_best_vs_exact": round(exact / best, 2),
                "baseline_per_window_s": round(window, 2),
                "baseline_batched_plain_s": round(plain, 2),
                "dense_stages_float32": dense_stages(perception, overview, False),
            })  # fmt: skip
            if bf16:
                row["dense_stages_bfloat16"] = dense_stages(perception, overview, True)
            if args.agreement:
                checked = perception
                if args.checkpoint and backbone == "tiny":
                    checked = Perception.from_registry(args.checkpoint, "latest", Path(tmp) / "c")
                    row["checkpoint"] = checked.version
                    row["localisation"] = localisation(checked, args.queries)
                row["agreement_float32"] = agreement(checked, overview, False)
                if bf16:
                    row["agreement_bfloat16"] = agreement(checked, overview, True)
            rows.append(row)
    result = {
        "machine": cpu_model(),
        "threads": torch.get_num_threads(),
        "bf16_units": bf16,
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
