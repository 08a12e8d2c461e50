"""Pairs of a checkpoint's own dataset as its encoders see them, for the probes: a seeded draw
from its training or held-out rounds, in validation views. Import it as ``checkpoint_pairs``."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np

from dataset.torch_datasets import ContrastivePairs
from dataset.versions import DatasetStore
from tasks.perception import Perception
from training.data import view_config

SPLIT_NAMES = {"train": "training", "test": "held-out"}


def checkpoint_pairs(
    perception: Perception,
    data: Path,
    split: Literal["train", "test"],
    pairs: int,
    *,
    tool: str,
    minimum: int = 1,
    correspondence: bool = False,
) -> ContrastivePairs:
    """``pairs`` pairs (drawn once with seed 0, in their dataset order) of ``split``'s rounds of
    the dataset the checkpoint was trained on, under ``data``; exits with a one-line message,
    prefixed ``tool``, where the checkpoint names no dataset or the split holds under
    ``minimum`` pairs. ``correspondence``: each item also says where its tactile view lies in
    its vision view (what pasting needs)."""
    manifest = perception.checkpoint.manifest
    if manifest.dataset.version is None:
        raise SystemExit(f"{tool}: checkpoint {manifest.version} names no dataset version")
    store = DatasetStore(data)
    dataset = store.load(manifest.dataset.version)
    reader = store.reader(dataset)
    rounds = dataset.splits.train if split == "train" else dataset.splits.test
    indices = reader.indices_of_rounds(rounds)
    if len(indices) < minimum:
        raise SystemExit(
            f"{tool}: dataset {dataset.id} holds {len(indices)} {SPLIT_NAMES[split]} pairs"
        )
    pick = np.random.default_rng(0).choice(len(indices), min(pairs, len(indices)), replace=False)
    return ContrastivePairs(
        reader,
        [indices[i] for i in sorted(pick.tolist())],
        config=view_config(manifest.model),
        seed=0,
        correspondence=correspondence,
    )
