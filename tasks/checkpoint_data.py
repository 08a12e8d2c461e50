"""The pairs a checkpoint was trained on or validated with: the dataset version its manifest
names, found in a data directory, and one split's pair indices, with a one-line error for each
thing a user can get wrong (no version named, a data directory without it, a split too small)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from dataset.errors import DatasetError
from dataset.manifest import Manifest
from dataset.reader import ShardReader
from dataset.versions import DatasetStore
from schemas.training import CheckpointManifest
from tasks.errors import TaskError

SPLIT_NAMES = {"train": "training", "test": "held-out"}


@dataclass(frozen=True)
class CheckpointSplit:
    dataset: Manifest
    reader: ShardReader
    indices: list[int]  # the split's pairs, in dataset order


def checkpoint_split(
    checkpoint: CheckpointManifest,
    data_dir: Path,
    split: Literal["train", "test"] = "test",
    minimum: int = 2,
) -> CheckpointSplit:
    """``split``'s pairs (its rounds') of the dataset version ``checkpoint`` was trained on;
    TaskError where it names none, ``data_dir`` lacks it, or the split holds under ``minimum``."""
    version = checkpoint.dataset.version
    if version is None:
        raise TaskError(
            f"checkpoint {checkpoint.version} names no dataset version; this needs the data it "
            "was trained on"
        )
    store = DatasetStore(data_dir)
    try:
        dataset = store.resolve(version)
    except DatasetError as err:  # an unknown version, or a data dir without it
        raise TaskError(
            f"dataset version {version} of checkpoint {checkpoint.version} is not in "
            f"{data_dir}: {err}"
        ) from None
    reader = store.reader(dataset)
    rounds = dataset.splits.train if split == "train" else dataset.splits.test
    indices = reader.indices_of_rounds(rounds)
    if len(indices) < minimum:
        raise TaskError(
            f"dataset version {version} holds {len(indices)} {SPLIT_NAMES[split]} pairs; "
            f"need >= {minimum}"
        )
    return CheckpointSplit(dataset, reader, indices)
