"""Task perception per 10 Hz reading on one CPU core: encode one tactile frame and decide.

- anomaly / search: ``Perception.embed_tactile`` (view + tactile encoder) + ``AnomalyDetector``
  (full 40-reading window) or ``FeatureSearch``; target <= 20 ms.
- follow: the tactile view + the rotation network on the centre and the two laterally shifted
  reference views (one batch of 3) + ``EdgeFollower``; target <= 60 ms. The reference views are
  fixed for a run (the shifts are in the reference's frame), so they are made once, untimed.

Networks are built from configuration with random weights (weights do not change speed),
published into a temporary registry and loaded with ``tasks.perception.Perception``, exactly as
a runner loads a checkpoint: the ``tiny`` backbone at 96 x 96 and RegNetY-800MF at 128 x 128.
Frames are real sim renders (20 N along the 3 mm knot scene's thread; camera at the start).

Baselines, measured in the same run on the same frames: the paper's L2 image-difference detector
(``tasks.baselines.ImageDiffAnomalyDetector``, full window) for anomaly/search, and the PyTouch
contact ellipse for following. Printed ratios: ours / target and ours / baseline.

Usage: OMP_NUM_THREADS=1 .venv/bin/python ops/bench/bench_tasks.py [--readings N] [--json]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import numpy.typing as npt  # noqa: E402
import torch  # noqa: E402
from machine import cpu_model  # noqa: E402
from random_checkpoint import random_perception  # noqa: E402

from hardware.sim.surface import Strand  # noqa: E402
from hardware.sim.world import SimWorld  # noqa: E402
from schemas.geometry import Pose  # noqa: E402
from tasks.baselines import ImageDiffAnomalyDetector, contact_ellipse  # noqa: E402
from tasks.perception import Perception  # noqa: E402
from tasks.primitives import (  # noqa: E402
    AnomalyDetector,
    EdgeFollower,
    FeatureSearch,
    reference_shifts_mm,
)
from tasks.scene import scene_rig_config  # noqa: E402

U8 = npt.NDArray[np.uint8]
TACTILE_MM_PER_PX = 0.05
CAMERA_MM_PER_PX = 0.125
TARGET_MS = {"anomaly": 20.0, "search": 20.0, "follow": 60.0}
MODELS = (("tiny", 96), ("regnet_y_800mf", 128))


def render_frames(n: int) -> tuple[list[U8], U8, npt.NDArray[np.float32]]:
    """``n`` tactile frames 1 mm apart along a thread (through its knot), one camera frame, and
    the round's no-contact background."""
    world = SimWorld(scene_rig_config("knot_3mm", 1))
    strand = next(o for o in world.surface.objects if isinstance(o, Strand))
    start = strand.knots[0][0] - 0.001 * n / 2
    frames = []
    for i in range(n):
        x, y = strand.line.at(start + 0.001 * i)
        z = world.pad_height_for_force(x, y, 0.0, 20.0)
        frames.append(world.render_tactile(Pose(x=x, y=y, z=z))[0])
    x, y = strand.line.at(start)
    camera = world.render_camera(world.true_camera_pose(Pose(x=x, y=y, z=0.0)))
    return frames, camera, world.round.tactile_background


def load_perception(root: Path, backbone: str, size: int) -> Perception:
    return random_perception(root, backbone, size, with_rotation=True)


def median_ms(step: Callable[[U8], object], frames: list[U8], warmup: int) -> float:
    """Median wall time of ``step`` per frame, after ``warmup`` untimed frames."""
    times = []
    for i, frame in enumerate(frames):
        t0 = time.perf_counter()
        step(frame)
        if i >= warmup:
            times.append((time.perf_counter() - t0) * 1000.0)
    return statistics.median(times)


def bench_model(
    perception: Perception,
    frames: list[U8],
    camera: U8,
    background: npt.NDArray[np.float32],
    readings: int,
) -> dict[str, float]:
    # the anomaly window is full for every timed reading: 40 warm-up readings, then the stream
    stream = [frames[i % len(frames)] for i in range(40 + readings)]
    detector = AnomalyDetector(threshold=-2.0)  # never fires: every reading takes the full path

    def anomaly(frame: U8) -> object:
        return detector.update(perception.embed_tactile(frame, TACTILE_MM_PER_PX, background))

    query = perception.embed_camera(camera, CAMERA_MM_PER_PX)
    search = FeatureSearch(query, threshold=2.0)

    def feature_search(frame: U8) -> object:
        return search.update(perception.embed_tactile(frame, TACTILE_MM_PER_PX, background))

    left, right = reference_shifts_mm(perception.field_mm)
    references = [
        perception.vision_view(camera, CAMERA_MM_PER_PX, 0.0, shift)
        for shift in ((0.0, 0.0), left, right)
    ]
    follower = EdgeFollower(bins=perception.config.rotation_bins)

    def follow(frame: U8) -> object:
        tactile = perception.tactile_view(frame, TACTILE_MM_PER_PX, background=background)
        pred = perception.rotation(references, [tactile])
        probs = pred.probs.numpy()
        conf = pred.confidence.numpy()
        return follower.update(probs[0], float(conf[1]), float(conf[2]))

    # the decision alone, on embeddings / distributions computed beforehand
    embeddings = perception.embed_tactile_views(
        [perception.tactile_view(f, TACTILE_MM_PER_PX, background=background) for f in frames]
    )
    alone = AnomalyDetector(threshold=-2.0)
    for e in embeddings[:40]:
        alone.update(e)
    decide = [embeddings[i % len(embeddings)] for i in range(readings)]
    t0 = time.perf_counter()
    for e in decide:
        alone.update(e)
    decide_ms = (time.perf_counter() - t0) * 1000.0 / len(decide)
    return {
        "anomaly_decision_only_ms": decide_ms,
        "anomaly_ms": median_ms(anomaly, stream, 40),
        "search_ms": median_ms(feature_search, stream, 5),
        "follow_ms": median_ms(follow, stream[: 5 + readings], 5),
    }


def bench_baselines(
    frames: list[U8], background: npt.NDArray[np.float32], readings: int
) -> dict[str, float]:
    stream = [frames[i % len(frames)] for i in range(40 + readings)]
    detector = ImageDiffAnomalyDetector(threshold=1e9)  # never fires: full window every reading
    return {
        "image_diff_ms": median_ms(detector.update, stream, 40),
        "ellipse_ms": median_ms(lambda f: contact_ellipse(f, background), stream[:readings], 3),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--readings", type=int, default=60, help="timed readings per case")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    frames, camera, background = render_frames(30)
    result: dict[str, object] = {
        "cpu": cpu_model(),
        "threads": torch.get_num_threads(),
        "load_average": round(os.getloadavg()[0], 2),
    }
    baseline = bench_baselines(frames, background, args.readings)
    result["baselines"] = {k: round(v, 2) for k, v in baseline.items()}
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for backbone, size in MODELS:
            perception = load_perception(Path(tmp), backbone, size)
            ours = bench_model(perception, frames, camera, background, args.readings)
            for task in ("anomaly", "search", "follow"):
                ms = ours[f"{task}_ms"]
                base = baseline["ellipse_ms"] if task == "follow" else baseline["image_diff_ms"]
                rows.append(
                    {
                        "model": f"{backbone}@{size}",
                        "decision_only_ms": round(ours["anomaly_decision_only_ms"], 3),
                        "task": task,
                        "ms": round(ms, 2),
                        "target_ms": TARGET_MS[task],
                        "ratio_to_target": round(ms / TARGET_MS[task], 2),
                        "baseline_ms": round(base, 2),
                        "ratio_to_baseline": round(ms / base, 2),
                    }
                )
    result["rows"] = rows
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(
        f"CPU: {result['cpu']}, {result['threads']} torch thread, "
        f"load average {result['load_average']}"
    )
    print(f"baselines: {result['baselines']}")
    for r in rows:
        if r["task"] == "anomaly":
            print(f"(anomaly decision alone, {r['model']}: {r['decision_only_ms']} ms)")
    print(
        "| model | task | ms / reading | target | ours / target | baseline ms | ours / baseline |"
    )
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['model']} | {r['task']} | {r['ms']} | {r['target_ms']} | "
            f"{r['ratio_to_target']} | {r['baseline_ms']} | {r['ratio_to_baseline']} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
