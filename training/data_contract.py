"""The batch contract between any torch Dataset and the trainer.

A dataset for contrastive training returns, per index, a :class:`PairSample`; one for the
rotation network a :class:`RotationSample`. ``torch.utils.data.default_collate`` stacks them into
the batches below. Extra keys (ids, rounds) are allowed and ignored by the trainer.

Images (S = the configured input side, 128 by default):

- ``vision``: float32 (1, S, S), grayscale in [0, 1]. No mean/std normalisation (as the authors'
  code); the vision encoder replicates it to 3 channels itself, so a dataset never has to.
- ``tactile``: float32 (3, S, S), RGB in [0, 1], already padded to square, rotated and resized
  as the dataset's preprocessing decides.
- ``tactile_2`` (optional, contrastive only): float32 (3, s, s), a second view of the same
  tactile image, any square side, for the within-modality term (``[training.loss]
  tactile_self_weight``).
- ``vision_2`` (optional, contrastive only): float32 (1, s, s), the same for the camera's image
  (``vision_self_weight``).
- ``correspondence`` (optional, contrastive only): float32 (2, 2, 3), where the tactile view's
  points lie on the gel and in the vision view (:func:`dataset.augment.pair_correspondence`),
  for the dense term and pasted pairs (``[training.loss] dense_weight``, ``paste_share``).
- ``label`` (rotation only): int64 scalar, the bin of the rotation applied to the tactile image
  relative to the vision image, computed with :func:`schemas.training.angle_to_bin` (bin k is
  centred on k * 360/N_b degrees, counter-clockwise positive as torchvision's ``rotate``).
  The rotation network stacks [vision x3, tactile] into its 6 input channels itself.

:func:`check_pair_batch` and :func:`check_rotation_batch` refuse a batch that breaks this, with a
message that says which key and what was expected, so a dataset bug fails at the first step.
"""

from __future__ import annotations

from typing import Any, NotRequired, TypedDict

import torch

from schemas.errors import SsvtpError


class PairSample(TypedDict):
    vision: torch.Tensor  # (1, S, S) float32 in [0, 1]
    tactile: torch.Tensor  # (3, S, S) float32 in [0, 1]
    tactile_2: NotRequired[torch.Tensor]  # (3, s, s) float32 in [0, 1]: the self term's view
    vision_2: NotRequired[torch.Tensor]  # (1, s, s) float32 in [0, 1]: the camera's self term
    correspondence: NotRequired[torch.Tensor]  # (2, 2, 3) float32: the pair's geometry
    sample_id: NotRequired[str]


class RotationSample(TypedDict):
    vision: torch.Tensor  # (1, S, S) float32 in [0, 1]
    tactile: torch.Tensor  # (3, S, S) float32 in [0, 1], rotated by the label's angle
    label: torch.Tensor  # () int64 in [0, N_b)
    sample_id: NotRequired[str]


class PairBatch(TypedDict):
    vision: torch.Tensor  # (B, 1, S, S)
    tactile: torch.Tensor  # (B, 3, S, S)
    tactile_2: NotRequired[torch.Tensor]  # (B, 3, s, s): a second view, the within-modality term
    vision_2: NotRequired[torch.Tensor]  # (B, 1, s, s): the camera's second view
    correspondence: NotRequired[torch.Tensor]  # (B, 2, 2, 3): the pairs' geometry


class RotationBatch(TypedDict):
    vision: torch.Tensor  # (B, 1, S, S)
    tactile: torch.Tensor  # (B, 3, S, S)
    label: torch.Tensor  # (B,) int64


class BatchContractError(SsvtpError):
    """A batch does not follow the data contract; the message says which part and how."""


def _check_image(batch: Any, key: str, channels: int, size: int | None) -> torch.Tensor:
    if not isinstance(batch, dict) or key not in batch:
        raise BatchContractError(f"a batch must be a dict with a {key!r} tensor")
    image = batch[key]
    if not isinstance(image, torch.Tensor):
        raise BatchContractError(f"batch[{key!r}] must be a tensor, got {type(image).__name__}")
    if image.dim() != 4 or image.shape[1] != channels:
        raise BatchContractError(
            f"batch[{key!r}] must be (B, {channels}, S, S), got {tuple(image.shape)}"
        )
    if size is not None and tuple(image.shape[2:]) != (size, size):
        raise BatchContractError(
            f"batch[{key!r}] must be {size} x {size} pixels, got {tuple(image.shape[2:])}"
        )
    if not image.is_floating_point():
        raise BatchContractError(f"batch[{key!r}] must be float in [0, 1], got {image.dtype}")
    return image


def check_pair_batch(batch: Any, size: int | None = None) -> PairBatch:
    vision = _check_image(batch, "vision", 1, size)
    tactile = _check_image(batch, "tactile", 3, size)
    if vision.shape[0] != tactile.shape[0]:
        raise BatchContractError(
            f"vision and tactile batch sizes differ ({vision.shape[0]} vs {tactile.shape[0]})"
        )
    out: PairBatch = {"vision": vision, "tactile": tactile}
    if "tactile_2" in batch:
        out["tactile_2"] = _check_second_view(batch, "tactile_2", 3, tactile.shape[0])
    if "vision_2" in batch:
        out["vision_2"] = _check_second_view(batch, "vision_2", 1, vision.shape[0])
    if "correspondence" in batch:
        geometry = batch["correspondence"]
        shape = (vision.shape[0], 2, 2, 3)
        if (
            not isinstance(geometry, torch.Tensor)
            or tuple(geometry.shape) != shape
            or not geometry.is_floating_point()
        ):
            got = tuple(geometry.shape) if isinstance(geometry, torch.Tensor) else type(geometry)
            raise BatchContractError(f"batch['correspondence'] must be float {shape}, got {got}")
        out["correspondence"] = geometry
    return out


def _check_second_view(batch: Any, key: str, channels: int, n: int) -> torch.Tensor:
    second = _check_image(batch, key, channels, None)
    if second.shape[0] != n or second.shape[2] != second.shape[3]:
        raise BatchContractError(
            f"batch[{key!r}] must be (B, {channels}, s, s) with B = {n}, got {tuple(second.shape)}"
        )
    return second


def check_rotation_batch(batch: Any, n_bins: int, size: int | None = None) -> RotationBatch:
    pair = check_pair_batch(batch, size)
    label = batch.get("label")
    if not isinstance(label, torch.Tensor) or label.dtype != torch.int64 or label.dim() != 1:
        raise BatchContractError("batch['label'] must be an int64 tensor of shape (B,)")
    if label.shape[0] != pair["vision"].shape[0]:
        raise BatchContractError("batch['label'] has a different batch size than the images")
    if label.numel() and (int(label.min()) < 0 or int(label.max()) >= n_bins):
        raise BatchContractError(f"batch['label'] must lie in [0, {n_bins}) (N_b = {n_bins})")
    return {"vision": pair["vision"], "tactile": pair["tactile"], "label": label}
