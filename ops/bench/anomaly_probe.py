"""How far the tactile embedding moves on the anomaly targets: the knot probe of BENCHMARKS.md.

For each scene (default: the 3 mm knot, the 1 mm knot and the nut under foam, on the first
evaluation seed), the sensor presses at 20 N every 2 mm along the anomaly trial's own path
(``tasks.sim_setups``, trial 0 unless ``--trial``: the path the detector slides). Each press is
embedded by the checkpoint's tactile encoder exactly as the task runner does
(``tasks.perception``, against the round's no-contact frame) and compared, by cosine similarity,
with the presses 18-40 mm of path before the first press whose footprint covers the target
(ground truth): the median of those similarities is what the press scores. A detector with
m1 = 0.3 fires where that falls below 0.3, so the first number to read is the lowest score
**on** the target beside the lowest **off** it (10 mm or more from any covering press).

But a detector stops only once the fall is *confirmed* (``tasks.primitives.AnomalyDetector``):
the median of the next 20 readings, taken at 20 % speed (0.2 mm apart at the paper's 1 cm/s and
10 Hz), must stay below m1 too. A score that dips at one offset of the target in the footprint
and climbs back a millimetre on is rejected. So the probe presses again every 0.2 mm over the
target (and 4 mm either side) and reports the lowest median of 20 consecutive such presses: the
detector can stop on the target only where that is below m1.

The weights come from a published checkpoint (``--registry DIR [--version V]``) or from a
training state file (``--state FILE --config TOML``: ``RUN/contrastive/state-*.safetensors`` of
a run directory under ``DATA/training/runs/``, or any copy of it), so a run can be probed while
it trains. ``--pooled`` compares the tactile trunk's pooled features instead of the embedding.
``--camera`` probes the other encoder on the same presses: the camera centred over each press
point at the path's yaw (the collector's placement, ``tasks.motion.look_at``), its central view
embedded by the vision encoder (with ``--pooled``, its trunk's pooled features): whether the
camera's encoder tells the target from its path, where the gel's may not.
Printed: one line a scene and trial (``--trial 0 1 2``: three trials' paths).

Usage: .venv/bin/python ops/bench/anomaly_probe.py --registry DATA/checkpoints
       .venv/bin/python ops/bench/anomaly_probe.py --state STATE --config ops/quality/cpu.toml
       .venv/bin/python ops/bench/anomaly_probe.py --registry DATA/checkpoints --camera
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
import tempfile
from pathlib import Path

import numpy as np
import numpy.typing as npt
import torch
from random_checkpoint import published_perception
from safetensors.torch import load_file

from hardware.base import GroundTruth, TactileFrame
from hardware.sim.tactile import TACTILE_MM_PER_PX
from hardware.sim.world import SimWorld
from schemas.config import Settings, load_config
from schemas.geometry import Pose
from tasks.motion import look_at
from tasks.perception import Perception
from tasks.primitives import SLOW_SPEED
from tasks.scene import EVAL_SEED_BASE, make_scene_rig
from tasks.scoring import touches
from tasks.sim_setups import sim_setup, sim_world
from tasks.sliding import SlideConfig, TaskSetup, footprint_m, rig_session
from training.trainer import network_state

U8 = npt.NDArray[np.uint8]
F32 = npt.NDArray[np.float32]
SCENES = ("knot_3mm", "knot_1mm", "lump")
STEP_M = 0.002
REFERENCE_M = (0.018, 0.040)  # of path before the first press on the target
FAR_M = 0.010
FORCE_N = 20.0
CONFIRM = 20  # readings (tasks.anomaly's n1)
CONFIRM_STEP_M = SlideConfig().step_m * SLOW_SPEED  # 0.2 mm between confirmation readings


class ProbeError(Exception):
    """A trial's path that the probe cannot score (no reference presses, no target)."""


def perception_from_state(state: Path, config_path: Path, root: Path) -> Perception:
    """A checkpoint of the config's model spec with the state's tactile and vision weights
    (loading it refuses weights of another model)."""
    config = load_config(Settings, config_path).training
    tensors = load_file(str(state))
    networks = {name: network_state(tensors, name) for name in ("vision", "tactile")}
    return published_perception(root, f"probe-{state.stem}", config, networks)


def path_points(setup: TaskSetup, step_m: float = STEP_M) -> list[tuple[float, float, float]]:
    """(x, y, arc length) every ``step_m`` along the trial's path."""
    points = [setup.start, *setup.path]
    out: list[tuple[float, float, float]] = []
    done = 0.0
    for (ax, ay), (bx, by) in itertools.pairwise(points):
        length = math.dist((ax, ay), (bx, by))
        k = math.ceil(done / step_m - 1e-9)
        while (s := k * step_m - done) <= length:
            t = s / length
            out.append((ax + t * (bx - ax), ay + t * (by - ay), done + s))
            k += 1
        done += length
    return out


def lowest_confirmation_median(scores: F32, confirm: int = CONFIRM) -> float:
    """The lowest median of ``confirm`` consecutive scores: what a confirmation that starts
    anywhere along them would decide on (inf when there are fewer than ``confirm``)."""
    if len(scores) < confirm:
        return math.inf
    windows = np.lib.stride_tricks.sliding_window_view(np.asarray(scores), confirm)
    return float(np.median(windows, axis=1).min())


def _unit_pooled(net: torch.nn.Module, inputs: torch.Tensor) -> F32:
    """An encoder's trunk features of a one-image batch (what its final layer maps to d),
    unit length."""
    with torch.inference_mode():
        _, features = net(inputs, pooled=True)
    out: F32 = torch.nn.functional.normalize(features, dim=-1)[0].numpy()
    return out


def pooled_features(perception: Perception, frame: U8, background: F32) -> F32:
    """The tactile trunk's pooled features of one frame: whether the trunk keeps what the
    embedding may drop."""
    view = perception.tactile_view(frame, TACTILE_MM_PER_PX, background=background)
    return _unit_pooled(perception.checkpoint.tactile, perception._tactile_tensor([view]))


def camera_features(perception: Perception, image: U8, mm_per_px: float, pooled: bool) -> F32:
    """The vision encoder's embedding of one camera image's central view (``pooled``: its
    trunk's pooled features)."""
    if not pooled:
        return perception.embed_camera(image, mm_per_px)
    view = perception.vision_view(image, mm_per_px)
    return _unit_pooled(perception.checkpoint.vision, perception._vision_tensor([view]))


def probe_scene(
    perception: Perception,
    preset: str,
    seed: int,
    pooled: bool = False,
    trial: int = 0,
    camera: bool = False,
) -> dict[str, float | str]:
    rig = make_scene_rig(preset, seed)
    with rig_session(rig):
        setup = sim_setup("anomaly", rig, trial)
        world: SimWorld = sim_world(rig)
        truth = rig.capabilities.ground_truth
        assert isinstance(truth, GroundTruth)
        background = world.round.tactile_background

        def press(x: float, y: float) -> tuple[F32, bool]:
            """The embedding of a 20 N press at (x, y), and whether it covers the target."""
            z = world.pad_height_for_force(x, y, setup.yaw, FORCE_N)
            pose = Pose(x=x, y=y, z=z, yaw=setup.yaw)
            frame, _ = world.render_tactile(pose)
            if camera:
                shot = look_at(rig, x, y, setup.yaw)
                embedding = camera_features(perception, shot.image, shot.mm_per_px, pooled)
            elif pooled:
                embedding = pooled_features(perception, frame, background)
            else:
                embedding = perception.embed_tactile(frame, TACTILE_MM_PER_PX, background)
            footprint = footprint_m(TactileFrame(frame, 0, TACTILE_MM_PER_PX))
            return embedding, touches(truth, pose, footprint, setup.targets)

        points = path_points(setup)
        pressed = [press(x, y) for x, y, _ in points]
        e = np.stack([embedding for embedding, _ in pressed])
        on = np.asarray([covers for _, covers in pressed])
        s = np.asarray([arc for _, _, arc in points])
        if not on.any():
            raise ProbeError(f"{preset} trial {trial}: no press of the path covers the target")
        first, last = s[on][0], s[on][-1]
        reference = (s >= first - REFERENCE_M[1]) & (s <= first - REFERENCE_M[0])
        if reference.sum() < 3:
            raise ProbeError(
                f"{preset} seed {seed} trial {trial}: fewer than 3 presses 18-40 mm before the "
                "target; try another --trial (its path starts elsewhere)"
            )
        # the confirmation's spacing over the target and one confirmation run either side
        run_m = CONFIRM * CONFIRM_STEP_M
        fine = [
            press(x, y)[0]
            for x, y, arc in path_points(setup, CONFIRM_STEP_M)
            if first - run_m <= arc <= last + run_m
        ]
    references = e[reference]
    score = np.median(e @ references.T, axis=1)
    fine_score = np.median(np.stack(fine) @ references.T, axis=1)
    far = np.min(np.abs(s[:, None] - s[on][None, :]), axis=1) >= FAR_M
    return {
        "scene": preset,
        "seed": seed,
        "trial": trial,
        "presses": len(s),
        "on_target_min": round(float(score[on].min()), 3),
        "on_target_confirmed_min": round(lowest_confirmation_median(fine_score), 3),
        "off_target_median": round(float(np.median(score[far])), 3),
        "off_target_min": round(float(score[far].min()), 3),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--registry", type=Path)
    parser.add_argument("--version", default="latest")
    parser.add_argument("--state", type=Path)
    parser.add_argument("--config", type=Path, help="the training config (with --state)")
    parser.add_argument("--scenes", nargs="+", default=list(SCENES))
    parser.add_argument("--seed", type=int, default=EVAL_SEED_BASE)
    parser.add_argument(
        "--trial", type=int, nargs="+", default=[0], help="the anomaly trials whose paths"
    )
    parser.add_argument(
        "--pooled", action="store_true", help="the trunk's pooled features, not the embedding"
    )
    parser.add_argument(
        "--camera", action="store_true", help="the vision encoder on camera views of the presses"
    )
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        if args.state is not None:
            if args.config is None:
                parser.error("--state needs --config (the run's model)")
            perception = perception_from_state(args.state, args.config, Path(tmp))
        elif args.registry is not None:
            perception = Perception.from_registry(args.registry, args.version, Path(tmp))
        else:
            parser.error("give --registry DIR or --state FILE --config TOML")
        for preset, trial in itertools.product(args.scenes, args.trial):
            try:
                row = probe_scene(perception, preset, args.seed, args.pooled, trial, args.camera)
            except ProbeError as error:  # one trial's path; the others still tell
                print(f"skipped: {error}", file=sys.stderr, flush=True)
                continue
            if args.json:
                print(json.dumps(row), flush=True)
            else:
                print(
                    f"{preset} seed {args.seed} trial {trial}: {row['presses']} presses; "
                    f"on the target lowest {row['on_target_min']}, confirmed (lowest median of "
                    f"{CONFIRM} presses {CONFIRM_STEP_M * 1000:.1f} mm apart) "
                    f"{row['on_target_confirmed_min']}; off it median "
                    f"{row['off_target_median']}, lowest {row['off_target_min']}",
                    flush=True,
                )
    return 0


if __name__ == "__main__":
    sys.exit(main())
