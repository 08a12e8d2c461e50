"""Pairing diagnostics: the contrastive phase with other pairings, same data, same recipe.

    OMP_NUM_THREADS=2 .venv/bin/python ops/bench/pairing_diagnostics.py --data DATA \\
        --config ops/quality/cpu.toml [--epochs 4] [--modes cross cross_raw camera tactile] \\
        [--work DIR] [--json]

Each mode trains the encoders with the project's trainer (``train_and_publish``, rotation off)
on the dataset's training rounds, with only the images of a pair changed:

- ``cross``: the method (camera <-> tactile, as the config prepares the tactile image);
- ``cross_raw``: camera <-> the raw tactile frame (no contact image): the LED gradient lever;
- ``camera``: camera <-> the same camera image (both encoders see it): no modality gap;
- ``tactile``: the tactile image <-> itself (its grey version for the vision encoder).

Same-image pairings are upper bounds with a catch: both views share the pixels and their noise,
so they also reward what no other pair could share. Scored by the project's protocol
(``tasks.quality``: 100 held-out candidates drawn at random, seeded, overall and per kind of
pair beside the ground-truth ceiling), on the un-augmented views of the same pairing. The
baseline of every lever is ``cross`` in the same run: read a lever by how far it moves the
pairing it is about.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader

from dataset.augment import AugmentConfig, contact_image
from dataset.torch_datasets import ContrastivePairs
from dataset.versions import DatasetStore
from schemas.config import Settings, load_config, validate_config
from schemas.training import TrainingConfig
from tasks.quality import label_pairs, retrieval_by_kind
from training.data import ContractView, augment_config
from training.loader import load_checkpoint_dir
from training.metrics import embed_pairs
from training.trainer import TrainingData, train_and_publish

MODES = ("cross", "cross_raw", "camera", "tactile")
_GREY = np.array([0.299, 0.587, 0.114], np.float32)


class _OwnFrames(ContrastivePairs):
    """A mode whose ``_frames`` make both views as they should reach the encoders: the base
    ``_raw`` makes no contact image of its tactile view (a camera image has no DIGIT background
    to take; a contact image is not taken twice)."""

    def _raw(self, position: int) -> tuple[np.ndarray, np.ndarray, Any]:
        config, self.config = self.config, _without_contact(self.config)
        try:
            return super()._raw(position)
        finally:
            self.config = config


class CameraBoth(_OwnFrames):
    """The camera image for both encoders (replicated to RGB for the tactile one)."""

    def _frames(self, index: int) -> tuple[np.ndarray, float, np.ndarray, float]:
        camera, _, record = self.reader.images(index)
        mm = record.camera_mm_per_px
        return camera, mm, np.repeat(camera[..., None], 3, axis=2), mm


class TactileBoth(_OwnFrames):
    """The tactile image (as the config prepares it) for both: grey for the vision encoder."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        # read here, not in _frames: _raw runs _frames with the contact image switched off
        self.contact_gain = self.config.contact_gain

    def _frames(self, index: int) -> tuple[np.ndarray, float, np.ndarray, float]:
        _, tactile, record = self.reader.images(index)
        gain = self.contact_gain
        if gain is not None:
            tactile = contact_image(tactile, self.reader.no_contact_frame(index), gain)
        grey = (tactile.astype(np.float32) @ _GREY).astype(np.uint8)
        mm = record.tactile_mm_per_px
        return grey, mm, tactile, mm


def _without_contact(config: AugmentConfig) -> AugmentConfig:
    from dataclasses import replace

    return replace(config, contact_gain=None)


def _mode_config(config: TrainingConfig, mode: str, epochs: int) -> TrainingConfig:
    data = config.model_dump(mode="json")
    data["rotation"]["enabled"] = False
    data["optim"]["epochs"] = epochs
    data["validation"]["every_epochs"] = max(1, epochs)
    data["run"]["progress"] = False
    if mode == "cross_raw":
        data["encoder"]["tactile_input"] = "frame"
    return validate_config(TrainingConfig, data)


def run_mode(
    mode: str, config: TrainingConfig, data_dir: Path, work: Path, epochs: int
) -> dict[str, Any]:
    cfg = _mode_config(config, mode, epochs)
    store = DatasetStore(data_dir)
    manifest = store.latest()
    reader = store.reader(manifest)
    train = reader.indices_of_rounds(manifest.splits.train)
    held = reader.indices_of_rounds(manifest.splits.test)
    kinds: dict[str, type[ContrastivePairs]] = {"camera": CameraBoth, "tactile": TactileBoth}
    kind = kinds.get(mode, ContrastivePairs)
    fit, view = augment_config(cfg, True), augment_config(cfg, False)

    def pairs(indices: list[int], aug: AugmentConfig) -> ContrastivePairs:
        return kind(reader, indices, config=aug, seed=cfg.run.seed)

    data = TrainingData(
        pairs_train=ContractView(pairs(train, fit), False),
        pairs_val=ContractView(pairs(held, view), False),
        lineage={"version": manifest.id, "note": f"pairing diagnostics: {mode}"},
    )
    started = time.perf_counter()
    published = train_and_publish(cfg, data, work / mode, work / "registry")
    assert published is not None
    seconds = time.perf_counter() - started
    loaded = load_checkpoint_dir(work / "registry" / published.version)
    batches = DataLoader(ContractView(pairs(held, view), False), batch_size=128)
    for net in (loaded.vision, loaded.tactile):
        net.eval()
    v, t = embed_pairs(
        loaded.vision, loaded.tactile, batches, cfg.encoder.input_size, torch.device("cpu")
    )
    by_kind = retrieval_by_kind(v, t, label_pairs(reader, held), cfg.validation.candidates)
    return {"mode": mode, "seconds": round(seconds, 1), "epochs": epochs, "retrieval": by_kind}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--config", type=Path, required=True, help="a config with [training]")
    parser.add_argument("--epochs", type=int, default=4)
    parser.add_argument("--modes", nargs="+", choices=MODES, default=list(MODES))
    parser.add_argument("--work", type=Path, default=Path("runs/pairing_diagnostics"))
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    config = load_config(Settings, args.config).training
    rows = [run_mode(m, config, args.data, args.work, args.epochs) for m in args.modes]
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    print("| pairing | top-1 v2t / t2v | top-5 v2t / t2v | felt top-5 v2t / t2v | minutes |")
    print("|---|---|---|---|---|")
    for row in rows:
        a, f = row["retrieval"]["all"], row["retrieval"].get("felt", {})
        print(
            f"| {row['mode']} | {a['v2t_top1']:.1%} / {a['t2v_top1']:.1%} | "
            f"{a['v2t_top5']:.1%} / {a['t2v_top5']:.1%} | "
            f"{f.get('v2t_top5', float('nan')):.1%} / {f.get('t2v_top5', float('nan')):.1%} | "
            f"{row['seconds'] / 60:.1f} |"
        )


if __name__ == "__main__":
    main()
