"""What orientation cues a dataset gives the rotation network, and whether the network finds them.

    OMP_NUM_THREADS=1 .venv/bin/python ops/bench/rotation_cues.py --data DATA [--version ID]
        [--coherence 0.3] [--epochs 60]

1. Frames: the orientation (structure tensor, mod 180 degrees) of each pair's camera centre and
   of its tactile image, and how coherent each is (0: isotropic, 1: one straight edge). Where both
   are coherent the two orientations must agree (the sim renders both in the tool frame); a
   histogram of the difference says whether they do.
2. Augmentation: the same on rotation pairs made by ``dataset.augment`` with a known relative
   turn; the difference must follow the turn, whatever the common angle.
3. Learning (``--epochs`` > 0): the project's trainer (rotation phase, the small network from
   scratch, the default optimiser and batch) on only the strongly oriented training pairs (both
   coherences above ``--coherence``), cross-modal and with the camera image standing in for the
   tactile one (same modality), validated on the strongly oriented held-out pairs.
"""

from __future__ import annotations

import argparse
import csv
import functools
import json
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt
import torch
from torch.utils.data import default_collate

from dataset.augment import AugmentConfig, apply_batch, draw_params, prescale
from dataset.reader import ShardReader
from dataset.torch_datasets import ContrastivePairs, RotationPairs
from dataset.versions import DatasetStore
from schemas.training import TrainingConfig
from training.data import ContractView, augment_config
from training.trainer import TrainingData, train_and_publish

SIZE = 96  # the quality run's input size
DISC_MM = 5.0  # orientation is measured inside this radius: no pad border at any angle


@functools.cache
def central_disc(h: int, w: int) -> npt.NDArray[np.float32]:
    """1 inside ``DISC_MM`` of the image centre, at the views' scale; 0 outside."""
    yy, xx = np.mgrid[0:h, 0:w]
    mm_per_px = AugmentConfig().field_mm / SIZE
    inside = np.hypot(xx - (w - 1) / 2, yy - (h - 1) / 2) * mm_per_px < DISC_MM
    return np.asarray(inside, dtype=np.float32)


def orientation(gray: npt.NDArray[np.float32]) -> tuple[float, float]:
    """Dominant orientation (degrees mod 180) and coherence inside the central disc."""
    smooth = cv2.GaussianBlur(gray, (0, 0), 1.5)
    gx = cv2.Sobel(smooth, cv2.CV_32F, 1, 0)
    gy = cv2.Sobel(smooth, cv2.CV_32F, 0, 1)
    disc = central_disc(*gray.shape)
    jxx, jyy, jxy = ((g * disc).sum() for g in (gx * gx, gy * gy, gx * gy))
    angle = float(np.degrees(0.5 * np.arctan2(2 * jxy, jxx - jyy)) % 180.0)
    coherence = float(np.hypot(jxx - jyy, 2 * jxy) / (jxx + jyy + 1e-9))
    return angle, coherence


def gray_of(image: npt.NDArray[np.uint8] | npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
    """One grayscale conversion for frames and views: the channels weigh differently, and a
    DIGIT's three lights show an edge differently in each."""
    gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image
    return np.asarray(gray, dtype=np.float32)


def prescaled(
    reader: ShardReader, config: AugmentConfig
) -> tuple[torch.Tensor, torch.Tensor, float, float]:
    cameras, tactiles = [], []
    camera_mm = tactile_mm = 0.0
    for i in range(len(reader)):
        camera, tactile, record = reader.images(i)
        camera, camera_mm = prescale(camera, record.camera_mm_per_px, config)
        tactile, tactile_mm = prescale(tactile, record.tactile_mm_per_px, config)
        cameras.append(camera)
        tactiles.append(tactile)
    cams, tacs = torch.from_numpy(np.stack(cameras)), torch.from_numpy(np.stack(tactiles))
    return cams, tacs, camera_mm, tactile_mm


def difference_histogram(a: list[float], b: list[float]) -> list[int]:
    diff = (np.asarray(b) - np.asarray(a)) % 180.0
    return [int(n) for n in np.histogram(diff, bins=9, range=(0.0, 180.0))[0]]


def frame_cues(
    cams: torch.Tensor, tacs: torch.Tensor, threshold: float
) -> tuple[npt.NDArray[np.float64], dict[str, object]]:
    """Per pair the weaker of the two coherences; the raw frames' orientation agreement."""
    h, w = tacs.shape[1:3]
    cy, cx = cams.shape[1] // 2, cams.shape[2] // 2
    rows = []
    for camera, tactile in zip(cams.numpy(), tacs.numpy(), strict=True):
        centre = camera[cy - h // 2 : cy + h // 2, cx - w // 2 : cx + w // 2]  # the tactile field
        rows.append((*orientation(gray_of(centre)), *orientation(gray_of(tactile))))
    r = np.array(rows)
    weaker = np.minimum(r[:, 1], r[:, 3])
    strong = weaker > threshold
    return weaker, {
        "pairs": len(r),
        "strongly_oriented": int(strong.sum()),
        "share_strongly_oriented": float(strong.mean()),
        "tactile_minus_camera_deg_histogram_20deg_bins": difference_histogram(
            r[strong, 0].tolist(), r[strong, 2].tolist()
        ),
    }


def augmentation_cues(
    cams: torch.Tensor, tacs: torch.Tensor, camera_mm: float, tactile_mm: float
) -> dict[str, list[int]]:
    """Orientation difference of augmented rotation pairs for a few common angles and turns."""
    config = AugmentConfig(size=SIZE, vision_channels=1, color=False, translate=0.0, hflip_p=0.0)
    out: dict[str, list[int]] = {}
    for common in (0.0, 30.0, 60.0):
        for turn in (0.0, 40.0):
            params = []
            for i in range(len(cams)):
                p = draw_params(np.random.default_rng(i), config, camera_mm, tactile_mm, True)
                p["v_angle"] = torch.tensor(common)
                p["t_angle"] = torch.tensor(common + turn)
                params.append(p)
            vision, touch = apply_batch(cams, tacs, default_collate(params), config)
            a = [orientation(v[0].numpy())[0] for v in vision]
            b = [orientation(gray_of(t.permute(1, 2, 0).numpy()))[0] for t in touch]
            out[f"common {common:.0f}, turn {turn:.0f}"] = difference_histogram(a, b)
    return out


class CameraAsTactile(RotationPairs):
    """Rotation pairs with the camera image, as three channels, in the tactile image's place:
    the same task with no modality gap."""

    def _frames(self, index: int) -> tuple[np.ndarray, float, np.ndarray, float]:
        camera, _, record = self.reader.images(index)
        mm = record.camera_mm_per_px
        return camera, mm, np.repeat(camera[..., None], 3, axis=2), mm


def train_strong(
    reader: ShardReader,
    train: list[int],
    val: list[int],
    epochs: int,
    same_modality: bool,
    workdir: Path,
) -> dict[str, dict[str, float]]:
    """The project's trainer, rotation phase only, on the given pairs; first and last epoch."""
    config = TrainingConfig.model_validate(
        {
            "encoder": {"backbone": "tiny", "input_size": SIZE},
            "optim": {"epochs": 0},
            "rotation": {"backbone": "tiny", "optim": {"epochs": epochs}},
            "run": {"progress": False, "threads": 1},
        }
    )
    kind = CameraAsTactile if same_modality else RotationPairs
    fit, held = augment_config(config, True), augment_config(config, False)

    def rotations(indices: list[int], views: AugmentConfig) -> ContractView:
        return ContractView(kind(reader, indices, config=views), with_label=True)

    def pairs(indices: list[int]) -> ContractView:  # the contrastive phase runs 0 epochs
        return ContractView(ContrastivePairs(reader, indices[:2], config=held), with_label=False)

    data = TrainingData(
        pairs_train=pairs(train),
        pairs_val=pairs(val),
        rotation_train=rotations(train, fit),
        rotation_val=rotations(val, held),
        lineage={"note": "rotation_cues: strongly oriented pairs only"},
    )
    run_dir = workdir / ("same" if same_modality else "cross")
    train_and_publish(config, data, run_dir, workdir / "registry")
    epochs_seen: dict[int, dict[str, float]] = {}
    for row in csv.DictReader((run_dir / "metrics.csv").open()):
        if row["phase"] == "rotation" and row["metric"] in ("epoch_loss", "rotation_within1"):
            epochs_seen.setdefault(int(row["epoch"]), {})[row["metric"]] = float(row["value"])
    ordered = [epochs_seen[e] for e in sorted(epochs_seen)]
    return {"first": ordered[0], "last": ordered[-1]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--version", help="dataset version (default: the latest)")
    parser.add_argument("--coherence", type=float, default=0.3)
    parser.add_argument("--epochs", type=int, default=0, help="train on strong pairs (0: skip)")
    args = parser.parse_args()
    torch.set_num_threads(1)

    store = DatasetStore(args.data)
    manifest = store.resolve(args.version) if args.version else store.latest()
    reader = store.reader(manifest)
    started = time.perf_counter()
    cams, tacs, camera_mm, tactile_mm = prescaled(reader, AugmentConfig(size=SIZE))
    weaker, result = frame_cues(cams, tacs, args.coherence)
    strong = np.flatnonzero(weaker > args.coherence)
    result["dataset"] = manifest.id
    result["augmented_strong_pairs"] = augmentation_cues(
        cams[strong], tacs[strong], camera_mm, tactile_mm
    )
    if args.epochs:
        strong_set = set(strong.tolist())
        train = [i for i in reader.indices_of_rounds(manifest.splits.train) if i in strong_set]
        val = [i for i in reader.indices_of_rounds(manifest.splits.test) if i in strong_set]
        result["strong_train_pairs"], result["strong_val_pairs"] = len(train), len(val)
        with tempfile.TemporaryDirectory() as workdir:
            for same in (False, True):
                name = "same_modality" if same else "cross_modal"
                result[name] = train_strong(reader, train, val, args.epochs, same, Path(workdir))
    result["wall_s"] = round(time.perf_counter() - started, 1)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
