"""Real training data: finished shards -> a dataset version -> the trainer's datasets and lineage.

Only what the collector has acknowledged is read: a dataset version holds finished shards only
(``DATA/shards/*.mcap``; a shard being written is ``*.mcap.inprogress`` and never matches), and
the dataset reader indexes complete samples only. The version is content-hashed and split by
round (:mod:`dataset.splits`): held-out rounds validate, never held-out samples, because
neighbouring grid points overlap.

The dataset package emits a few keys the trainer does not know (``index``, ``relative_deg``) and,
by default, a 3-channel vision image; :class:`ContractView` adapts at this boundary to
:mod:`training.data_contract` (1-channel vision, int64 labels) instead of teaching either side
about the other.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch.utils.data import Dataset, default_collate

from dataset.augment import AugmentConfig
from dataset.manifest import Manifest
from dataset.reader import ShardReader
from dataset.torch_datasets import ContrastivePairs, RotationPairs
from dataset.versions import DatasetStore, create_version
from schemas.errors import SsvtpError
from schemas.shards import SHARD_DIR
from schemas.training import DatasetLineage, ModelSpec, ShardRef, TrainingConfig
from training.data_contract import check_pair_batch, check_rotation_batch
from training.trainer import TrainingData

Item = dict[str, torch.Tensor]


class TrainingDataError(SsvtpError):
    """The data cannot be trained on (missing, empty, no held-out rounds); says why."""


class ContractView(Dataset[Item]):
    """A dataset item reduced to the keys of the batch contract, with its dtypes."""

    def __init__(
        self,
        inner: ContrastivePairs | RotationPairs,
        with_label: bool,
        groups: Sequence[int] | None = None,
        positions: Sequence[tuple[float, float]] | None = None,
    ) -> None:
        self.inner = inner
        self.with_label = with_label
        self.groups = groups  # each sample's collection round (batches of one surface)
        self.positions = positions  # each sample's tactile x, y (batches of neighbours)

    def __len__(self) -> int:
        return len(self.inner)

    def set_epoch(self, epoch: int) -> None:
        self.inner.set_epoch(epoch)

    def __getitem__(self, position: int) -> Item:
        item = self.inner[position]
        out: Item = {"vision": item["vision"], "tactile": item["tactile"]}
        for second in ("tactile_2", "vision_2", "correspondence"):
            if second in item:
                out[second] = item[second]
        if self.with_label:
            out["label"] = item["label"].to(torch.int64)
        return out


def augment_config(config: TrainingConfig, train: bool) -> AugmentConfig:
    """The paper's augmentations for training; none for validation (the same crops every time,
    so two checkpoints are scored on identical inputs)."""
    return AugmentConfig(
        size=config.encoder.input_size,
        rotation_bins=config.rotation.bins,
        vision_channels=1,  # the contract: the vision encoder replicates grayscale itself
        geometry=train,
        color=train,
        contact_gain=config.encoder.contact_gain,
        vision_offset_mm=config.augment.vision_offset_mm if train else None,
        blur_share=config.augment.blur_share if train else 0.0,
        blur_sigma_mm=config.augment.blur_sigma_mm,
    )


def view_config(spec: ModelSpec) -> AugmentConfig:
    """The views a published checkpoint takes at inference: its validation's, from its spec."""
    return AugmentConfig(
        size=spec.input_size,
        rotation_bins=spec.rotation_bins or 18,
        vision_channels=1,
        geometry=False,
        color=False,
        contact_gain=spec.tactile_contact_gain,
    )


def lineage_of(manifest: Manifest) -> DatasetLineage:
    return DatasetLineage(
        version=manifest.id,
        shards=[ShardRef(path=s.path, sha256=s.sha256) for s in manifest.shards],
        samples=manifest.samples,
    )


def check_data_dir(data_dir: Path) -> None:
    if not data_dir.is_dir():
        raise TrainingDataError(f"the data directory {data_dir} does not exist")


def dataset_version(
    data_dir: Path,
    version: str | None = None,
    *,
    test_fraction: float = 0.1,
    seed: int = 0,
    progress: bool = False,
) -> Manifest:
    """An existing version (id, prefix or 'latest') or a new one of every finished shard."""
    check_data_dir(data_dir)
    if version is not None:
        return DatasetStore(data_dir).resolve(version)
    if not any((data_dir / SHARD_DIR).glob("*.mcap")):
        raise TrainingDataError(
            f"{data_dir} holds no finished shards ({SHARD_DIR}/*.mcap); collect some first"
        )
    try:
        manifest, _ = create_version(
            data_dir, test_fraction=test_fraction, seed=seed, progress=progress
        )
    except ValueError as err:
        raise TrainingDataError(str(err)) from None
    return manifest


@dataclass
class Built:
    data: TrainingData
    manifest: Manifest
    reader: ShardReader
    train_samples: int
    val_samples: int


def build_training_data(
    config: TrainingConfig, data_dir: Path, manifest: Manifest, *, seed: int | None = None
) -> Built:
    """Train on the version's train rounds, validate on its held-out rounds."""
    reader = DatasetStore(data_dir).reader(manifest)
    train = reader.indices_of_rounds(manifest.splits.train)
    val = reader.indices_of_rounds(manifest.splits.test)
    if len(train) < 2:
        raise TrainingDataError(
            f"dataset version {manifest.id} has {len(train)} training samples; at least 2 are "
            "needed (collect more rounds)"
        )
    if len(val) < 2:
        raise TrainingDataError(
            f"dataset version {manifest.id} holds out {len(val)} samples (rounds "
            f"{manifest.splits.test}); validation needs at least one held-out round of 2 or more "
            "samples (collect at least two rounds)"
        )
    seed = config.run.seed if seed is None else seed
    fit, held = augment_config(config, True), augment_config(config, False)

    def pairs(
        indices: Sequence[int],
        aug: AugmentConfig,
        positions: Sequence[tuple[float, float]] | None = None,
        self_crops: tuple[tuple[float, float] | None, tuple[float, float] | None] = (None, None),
        correspondence: bool = False,
    ) -> ContractView:
        rounds = [reader.refs[i].round for i in indices]
        tactile_crop, vision_crop = self_crops
        inner = ContrastivePairs(
            reader,
            indices,
            config=aug,
            seed=seed,
            self_crop=tactile_crop,
            vision_self_crop=vision_crop,
            correspondence=correspondence,
        )
        return ContractView(inner, False, rounds, positions)

    def rotations(indices: Sequence[int], aug: AugmentConfig) -> ContractView:
        return ContractView(RotationPairs(reader, indices, config=aug, seed=seed), True)

    optim = config.optim
    clustered = optim.same_round_share > 0 and optim.same_round_neighbours > 0
    with_rotation = config.rotation.enabled
    data = TrainingData(
        pairs_train=pairs(
            train,
            fit,
            tactile_positions(reader, train) if clustered else None,
            (
                config.augment.tactile_self_crop if config.loss.tactile_self_weight > 0 else None,
                config.augment.vision_self_crop if config.loss.vision_self_weight > 0 else None,
            ),
            correspondence=config.loss.needs_correspondence,
        ),
        pairs_val=pairs(val, held),
        rotation_train=rotations(train, fit) if with_rotation else None,
        rotation_val=rotations(val, held) if with_rotation else None,
        lineage=lineage_of(manifest).model_dump(mode="json"),
    )
    check_contract(data, config)
    return Built(data, manifest, reader, len(train), len(val))


def tactile_positions(
    reader: ShardReader, indices: Sequence[int]
) -> list[tuple[float, float]] | None:
    """Each sample's tactile contact x, y from its record (about 1 ms a sample: the record is
    read without its images); None where any pose is unknown (imported samples)."""
    positions = []
    for i in indices:
        record = reader.record(i)
        if not record.measured:
            return None
        positions.append((record.tactile_pose.x, record.tactile_pose.y))
    return positions


def check_contract(data: TrainingData, config: TrainingConfig) -> None:
    """Collate two items of each dataset and check them now, not at the first training step."""
    size, bins = config.encoder.input_size, config.rotation.bins
    checks: list[tuple[Dataset[Any] | None, bool]] = [
        (data.pairs_train, False),
        (data.pairs_val, False),
        (data.rotation_train, True),
        (data.rotation_val, True),
    ]
    for dataset, rotation in checks:
        if dataset is None:
            continue
        batch = default_collate([dataset[0], dataset[1]])
        if rotation:
            check_rotation_batch(batch, bins, size)
        else:
            check_pair_batch(batch, size)
