"""What orientation cues a dataset gives the rotation network, and whether the network finds them.

    OMP_NUM_THREADS=1 .venv/bin/python ops/bench/rotation_cues.py --data DATA [--version ID]
        [--coherence 0.3] [--epochs 60]

1. Frames: the orientation (structure tensor, mod 180 degrees) of each pair's camera centre and
   of its tactile image, and how coherent each is (0: isotropic, 1: one straight edge). Where both
   are coherent the two orientations must agree (the sim renders both in the tool frame); a
   histogram of the difference says whether they do.
2. Augmentation: the same on rotation pairs made by ``dataset.augment`` with a known relative
   turn; the difference must follow the turn, whatever the common angle.
3. Learning (``--epochs`` > 0): the configured small rotation network trained from scratch on only
   the strongly oriented training pairs (both coherences above ``--coherence``), cross-modal and
   with the camera image standing in for the tactile one (same modality), validated on the
   strongly oriented held-out pairs. The pairs go through the training augmentation batched in
   memory (``apply_batch``), not the DataLoader.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt
import torch
import torch.nn.functional as F  # noqa: N812
from torch.utils.data import default_collate

from dataset.augment import AugmentConfig, apply_batch, draw_params, prescale
from dataset.reader import ShardReader
from dataset.versions import DatasetStore
from schemas.training import RotationConfig
from training.metrics import rotation_accuracy
from training.rotation import build_rotation_net

SIZE = 96  # the quality run's input size
DISC_MM = 5.0  # orientation is measured inside this radius: no pad border at any angle


def orientation(gray: npt.NDArray[np.float32]) -> tuple[float, float]:
    """Dominant orientation (degrees mod 180) and coherence inside the central disc."""
    smooth = cv2.GaussianBlur(gray, (0, 0), 1.5)
    gx = cv2.Sobel(smooth, cv2.CV_32F, 1, 0)
    gy = cv2.Sobel(smooth, cv2.CV_32F, 0, 1)
    h, w = gray.shape
    yy, xx = np.mgrid[0:h, 0:w]
    mm_per_px = 16.0 / SIZE
    disc = (np.hypot(xx - (w - 1) / 2, yy - (h - 1) / 2) * mm_per_px < DISC_MM).astype(np.float32)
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


def train_strong(
    cams: torch.Tensor,
    tacs: torch.Tensor,
    mm: tuple[float, float],
    train: npt.NDArray[np.int64],
    val: npt.NDArray[np.int64],
    epochs: int,
    same_modality: bool,
) -> list[dict[str, float]]:
    torch.manual_seed(0)
    fit = AugmentConfig(size=SIZE, vision_channels=1)
    held = AugmentConfig(size=SIZE, vision_channels=1, color=False)
    net = build_rotation_net(RotationConfig(backbone="tiny"))
    optimiser = torch.optim.Adam(net.parameters(), lr=1e-3)
    camera_mm, tactile_mm = mm

    def views(
        idx: npt.NDArray[np.int64], config: AugmentConfig, epoch: int
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        second_mm = camera_mm if same_modality else tactile_mm
        params = default_collate(
            [
                draw_params(
                    np.random.default_rng([0, epoch, int(i)]), config, camera_mm, second_mm, True
                )
                for i in idx
            ]
        )
        second = (
            cams[idx][..., None].expand(-1, -1, -1, 3).contiguous() if same_modality else tacs[idx]
        )
        vision, touch = apply_batch(cams[idx], second, params, config)
        return vision, touch, params["label"]

    val_v, val_t, val_labels = views(val, held, 0)
    history = []
    for epoch in range(1, epochs + 1):
        order = np.random.default_rng([1, epoch]).permutation(train)
        total, steps = 0.0, 0
        for start in range(0, len(order) - 32 + 1, 32):
            vision, touch, labels = views(order[start : start + 32], fit, epoch)
            loss = F.cross_entropy(net(vision, touch), labels)
            optimiser.zero_grad()
            loss.backward()  # type: ignore[no-untyped-call]
            torch.nn.utils.clip_grad_norm_(net.parameters(), 0.5)
            optimiser.step()
            total, steps = total + loss.item(), steps + 1
        net.eval()
        with torch.no_grad():
            predicted = net(val_v, val_t).argmax(-1)
        net.train()
        row = {"epoch": epoch, "train_loss": total / max(1, steps)}
        row.update(rotation_accuracy(predicted, val_labels, 18))
        history.append(row)
        print(json.dumps(row), flush=True)
    return history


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
        train = np.intersect1d(strong, reader.indices_of_rounds(manifest.splits.train))
        val = np.intersect1d(strong, reader.indices_of_rounds(manifest.splits.test))
        result["strong_train_pairs"], result["strong_val_pairs"] = len(train), len(val)
        for same in (False, True):
            name = "same_modality" if same else "cross_modal"
            history = train_strong(
                cams, tacs, (camera_mm, tactile_mm), train, val, args.epochs, same
            )
            result[name] = {"first": history[0], "last": history[-1]}
    result["wall_s"] = round(time.perf_counter() - started, 1)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
