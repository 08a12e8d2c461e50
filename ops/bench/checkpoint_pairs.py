"""Pairs of a checkpoint's own dataset as its encoders see them, for the probes: a seeded draw
from its training or held-out rounds, in validation views. Import it as ``checkpoint_pairs``."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np

from dataset.torch_datasets import ContrastivePairs
from tasks.checkpoint_data import checkpoint_split
from tasks.errors import TaskError
from tasks.perception import Perception
from training.data import view_config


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
    prefixed ``tool``, where the checkpoint names no dataset, ``data`` lacks it, or the split
    holds under ``minimum`` pairs. ``correspondence``: each item also says where its tactile
    view lies in its vision view (what pasting needs)."""
    try:
        found = checkpoint_split(perception.checkpoint.manifest, data, split, minimum)
    except TaskError as err:
        raise SystemExit(f"{tool}: {err}") from None
    reader, indices = found.reader, found.indices
    pick = np.random.default_rng(0).choice(len(indices), min(pairs, len(indices)), replace=False)
    return ContrastivePairs(
        reader,
        [indices[i] for i in sorted(pick.tolist())],
        config=view_config(perception.checkpoint.manifest.model),
        seed=0,
        correspondence=correspondence,
    )
