"""Torch datasets over a shard reader: contrastive pairs and rotation pairs.

Each item is augmented with parameters drawn from ``default_rng([seed, epoch, sample index])``:
the same seed and epoch give the same pairs, whatever the worker count or batch order. The
reader is pickled into each DataLoader worker without open files, so every worker opens its own.

``augment="cpu"`` (default) augments each item in the worker (OpenCV). ``augment="device"``
returns the prescaled uint8 images with the drawn parameters; :func:`augment_on_device` then
augments the collated batch on the GPU (torch), with the same parameters and so the same pairs.

With ``config.contact_gain`` set, the tactile image becomes the contact image
(:func:`dataset.augment.contact_image`) against the round's no-contact frame
(:meth:`dataset.reader.ShardReader.no_contact_frame`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch.utils.data import Dataset

from dataset.augment import (
    AugmentConfig,
    Params,
    apply_batch,
    apply_numpy,
    contact_image,
    draw_params,
    pair_correspondence,
    prescale,
    self_view_params,
    tactile_self_view,
    vision_self_view,
)
from dataset.reader import ShardReader

Item = dict[str, torch.Tensor]


class _PairDataset(Dataset[Item]):
    rotation_pair = False

    def __init__(
        self,
        reader: ShardReader,
        indices: Sequence[int] | None = None,
        *,
        config: AugmentConfig | None = None,
        seed: int = 0,
        augment: str = "cpu",
    ) -> None:
        if augment not in ("cpu", "device"):
            raise ValueError(f"augment must be 'cpu' or 'device', got {augment!r}")
        self.reader = reader
        self.indices = list(range(len(reader))) if indices is None else list(indices)
        self.config = config or AugmentConfig()
        self.seed = seed
        self.epoch = 0
        self.augment = augment

    def set_epoch(self, epoch: int) -> None:
        """New augmentations each epoch (call it before iterating the DataLoader)."""
        self.epoch = epoch

    def __len__(self) -> int:
        return len(self.indices)

    def _frames(self, index: int) -> tuple[np.ndarray, float, np.ndarray, float]:
        """Sample ``index``'s camera and tactile images with their mm per pixel."""
        camera, tactile, record = self.reader.images(index)
        return camera, record.camera_mm_per_px, tactile, record.tactile_mm_per_px

    def _raw(self, position: int) -> tuple[np.ndarray, np.ndarray, Params]:
        index = self.indices[position]
        camera, camera_mm, tactile, tactile_mm = self._frames(index)
        if self.config.contact_gain is not None:
            background = self.reader.no_contact_frame(index)
            tactile = contact_image(tactile, background, self.config.contact_gain)
        camera, camera_mm = prescale(camera, camera_mm, self.config)
        tactile, tactile_mm = prescale(tactile, tactile_mm, self.config)
        rng = np.random.default_rng([self.seed, self.epoch, index])
        params = draw_params(
            rng, self.config, camera_mm, tactile_mm, rotation_pair=self.rotation_pair
        )
        params["index"] = torch.tensor(index)
        return camera, tactile, params

    def __getitem__(self, position: int) -> Item:
        camera, tactile, params = self._raw(position)
        if self.augment == "device":
            # copies: the chunk buffers are read-only and torch wants writable memory
            return {
                "camera": torch.from_numpy(camera.copy()),
                "tactile_raw": torch.from_numpy(tactile.copy()),
                **params,
            }
        vision, touch = apply_numpy(camera, tactile, params, self.config)
        return self._item(vision, touch, params)

    def _item(self, vision: torch.Tensor, tactile: torch.Tensor, params: Params) -> Item:
        return {"vision": vision, "tactile": tactile, "index": params["index"]}


class ContrastivePairs(_PairDataset):
    """(vision, tactile) at 128 x 128 with independent augmentations per modality.

    ``self_crop`` set: each item also carries ``tactile_2``, a second view of the same tactile
    image (:func:`dataset.augment.self_view_params`: a crop of that range of the field, its own
    turn and jitter) for a within-modality loss term; ``vision_self_crop`` likewise
    ``vision_2``, of the camera image. Their draws come from generators of their own, so the
    pair itself is the same with or without them. ``correspondence``: each item also carries
    where its tactile view lies in its vision view
    (:func:`dataset.augment.pair_correspondence`), for a dense cross-modal loss term. CPU
    augmentation only.
    """

    def __init__(
        self,
        reader: ShardReader,
        indices: Sequence[int] | None = None,
        *,
        config: AugmentConfig | None = None,
        seed: int = 0,
        augment: str = "cpu",
        self_crop: tuple[float, float] | None = None,
        vision_self_crop: tuple[float, float] | None = None,
        correspondence: bool = False,
    ) -> None:
        super().__init__(reader, indices, config=config, seed=seed, augment=augment)
        if (self_crop is not None or vision_self_crop is not None) and augment != "cpu":
            raise ValueError("a second view (self_crop, vision_self_crop) needs augment='cpu'")
        if correspondence and augment != "cpu":
            raise ValueError("correspondence needs augment='cpu'")
        self.self_crop = self_crop
        self.vision_self_crop = vision_self_crop
        self.correspondence = correspondence

    def __getitem__(self, position: int) -> Item:
        if self.self_crop is None and self.vision_self_crop is None and not self.correspondence:
            return super().__getitem__(position)
        camera, tactile, params = self._raw(position)
        vision, touch = apply_numpy(camera, tactile, params, self.config)
        index = int(params["index"])
        item = self._item(vision, touch, params)
        if self.correspondence:
            tactile_mm = float(params["tactile_mm_per_px"])
            height, width = tactile.shape[:2]
            item["correspondence"] = pair_correspondence(
                params, self.config, width * tactile_mm, height * tactile_mm
            )
        if self.self_crop is not None:
            rng = np.random.default_rng([self.seed, self.epoch, index, 1])
            second = self_view_params(rng, self.config, self.self_crop)
            tactile_mm = float(params["tactile_mm_per_px"])
            item["tactile_2"] = tactile_self_view(tactile, tactile_mm, second, self.config)
        if self.vision_self_crop is not None:
            rng = np.random.default_rng([self.seed, self.epoch, index, 2])
            second = self_view_params(rng, self.config, self.vision_self_crop, "vision")
            camera_mm = float(params["camera_mm_per_px"])
            item["vision_2"] = vision_self_view(camera, camera_mm, second, self.config)
        return item


class RotationPairs(_PairDataset):
    """(vision, tactile, label): one rotation for the pair plus a relative rotation of the
    tactile image; the label is its bin of ``config.rotation_bins`` (bin k centred on
    k * 360/N_b degrees, counter-clockwise on screen)."""

    rotation_pair = True

    def _item(self, vision: torch.Tensor, tactile: torch.Tensor, params: Params) -> Item:
        return {
            "vision": vision,
            "tactile": tactile,
            "label": params["label"],
            "relative_deg": params["relative_deg"],
            "index": params["index"],
        }


def augment_on_device(
    batch: dict[str, torch.Tensor], config: AugmentConfig, device: torch.device | str
) -> Item:
    """Augment a batch collated from ``augment="device"`` items on ``device``."""
    camera = batch["camera"].to(device, non_blocking=True)
    tactile = batch["tactile_raw"].to(device, non_blocking=True)
    params = {k: v for k, v in batch.items() if k not in ("camera", "tactile_raw")}
    vision, touch = apply_batch(camera, tactile, params, config)
    out: Item = {"vision": vision, "tactile": touch, "index": batch["index"]}
    if bool((batch["label"] >= 0).all()):
        out["label"] = batch["label"].to(device)
        out["relative_deg"] = batch["relative_deg"]
    return out
