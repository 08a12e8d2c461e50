"""A fetched checkpoint as the task runners use it: images in, embeddings and rotations out.

Images go through the same geometry as validation (``dataset.augment.view``: prescale, then the
central 16 mm square, no random draws), so a runner sees what the checkpoint was scored on.
A checkpoint whose tactile networks take contact images (``ModelSpec.tactile_contact_gain``)
needs the sensor's no-contact frame with every tactile frame: a runner records one before it
touches anything (:func:`tasks.sliding.background_at`), as PyTouch does.
Everything runs under ``torch.inference_mode`` on the CPU unless a device is given.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt
import torch

from dataset.augment import contact_image, view
from hardware.registry import Rig
from tasks.errors import TaskError
from training.data import view_config
from training.loader import LoadedCheckpoint, load_checkpoint
from training.rotation import RotationPrediction, predict_from_logits

U8 = npt.NDArray[np.uint8]
F32 = npt.NDArray[np.float32]


class PerceptionError(TaskError):
    """A checkpoint that cannot do what a task asks (no rotation network, for one)."""


def trial_background(
    perception: Perception, rig: Rig, point: tuple[float, float], yaw: float
) -> U8 | None:
    """The sensor's no-contact frame over ``point``, taken at the safe height before a trial,
    when the checkpoint needs one (None otherwise: nothing moves)."""
    if not perception.needs_background:
        return None
    from tasks.sliding import background_at  # the sliding loop's own placement

    return background_at(rig, point, yaw).image


class Perception:
    """Vision and tactile encoders (and the rotation network) of one checkpoint."""

    def __init__(
        self, checkpoint: LoadedCheckpoint, device: str = "cpu", batch_size: int = 256
    ) -> None:
        self.checkpoint = checkpoint
        self.device = torch.device(device)
        self.batch_size = batch_size
        spec = checkpoint.manifest.model
        self.embed_dim = spec.embed_dim
        self.config = view_config(spec)
        for net in (checkpoint.vision, checkpoint.tactile, checkpoint.rotation):
            if net is not None:
                net.to(self.device).eval()

    @classmethod
    def from_registry(
        cls, registry: str | Path, version: str = "latest", cache_dir: Path | None = None
    ) -> Perception:
        return cls(load_checkpoint(registry, version, cache_dir))

    @property
    def version(self) -> str:
        return self.checkpoint.manifest.version

    @property
    def field_mm(self) -> float:
        return self.config.field_mm

    # --- images -> network inputs -----------------------------------------------------------

    def vision_view(
        self,
        camera: U8,
        mm_per_px: float,
        angle_deg: float = 0.0,
        shift_mm: tuple[float, float] = (0.0, 0.0),
    ) -> U8:
        """The central 16 mm of a grayscale image, turned and shifted (size x size uint8)."""
        return view(camera, mm_per_px, self.config, angle_deg, shift_mm)

    @property
    def needs_background(self) -> bool:
        """Whether tactile frames must come with the sensor's no-contact frame."""
        return self.config.contact_gain is not None

    def tactile_view(
        self,
        tactile: U8,
        mm_per_px: float,
        angle_deg: float = 0.0,
        background: U8 | F32 | None = None,
    ) -> U8:
        """A tactile frame (as the checkpoint takes it: the raw frame, or its contact image
        against ``background``) padded to the 16 mm square (size x size x 3 uint8)."""
        gain = self.config.contact_gain
        if gain is not None:
            if background is None:
                raise PerceptionError(
                    f"checkpoint {self.version} takes contact images: give the sensor's "
                    "no-contact frame with each tactile frame"
                )
            tactile = contact_image(tactile, background, gain)
        return view(tactile, mm_per_px, self.config, angle_deg, border=self.config.tactile_border)

    @staticmethod
    def _vision_tensor(views: Sequence[U8]) -> torch.Tensor:
        batch = np.stack([np.asarray(v, np.uint8) for v in views])
        return torch.from_numpy(batch).unsqueeze(1).float().div_(255.0)

    @staticmethod
    def _tactile_tensor(views: Sequence[U8]) -> torch.Tensor:
        batch = np.stack([np.asarray(v, np.uint8) for v in views])
        return torch.from_numpy(batch).permute(0, 3, 1, 2).float().div_(255.0)

    # --- embeddings -------------------------------------------------------------------------

    def _run(self, net: torch.nn.Module, inputs: torch.Tensor) -> F32:
        out = []
        with torch.inference_mode():
            for start in range(0, len(inputs), self.batch_size):
                chunk = inputs[start : start + self.batch_size].to(self.device)
                out.append(net(chunk).float().cpu())
        if not out:
            return np.zeros((0, self.embed_dim), np.float32)
        return np.asarray(torch.cat(out).numpy(), dtype=np.float32)

    def embed_vision_views(self, views: Sequence[U8]) -> F32:
        """(N, d) unit vectors for N vision views (from :meth:`vision_view`)."""
        return self._run(self.checkpoint.vision, self._vision_tensor(views))

    def embed_tactile_views(self, views: Sequence[U8]) -> F32:
        """(N, d) unit vectors for N tactile views (from :meth:`tactile_view`)."""
        return self._run(self.checkpoint.tactile, self._tactile_tensor(views))

    def embed_camera(self, camera: U8, mm_per_px: float) -> F32:
        """(d,) embedding of one camera image, centre crop, no rotation."""
        out: F32 = self.embed_vision_views([self.vision_view(camera, mm_per_px)])[0]
        return out

    def embed_tactile(
        self, tactile: U8, mm_per_px: float, background: U8 | F32 | None = None
    ) -> F32:
        """(d,) embedding of one tactile frame (``background``: see :meth:`tactile_view`)."""
        view_ = self.tactile_view(tactile, mm_per_px, background=background)
        out: F32 = self.embed_tactile_views([view_])[0]
        return out

    # --- rotation ---------------------------------------------------------------------------

    def rotation(
        self, vision_views: Sequence[U8], tactile_views: Sequence[U8]
    ) -> RotationPrediction:
        """The rotation network on paired views (one tactile view may serve every vision view)."""
        net = self.checkpoint.rotation
        if net is None:
            raise PerceptionError(
                f"checkpoint {self.version} has no rotation network; edge following needs one"
            )
        vision = self._vision_tensor(vision_views)
        tactile = self._tactile_tensor(tactile_views)
        if len(tactile) == 1 and len(vision) > 1:
            tactile = tactile.expand(len(vision), -1, -1, -1)
        if len(tactile) != len(vision):
            raise ValueError(f"{len(vision)} vision views but {len(tactile)} tactile views")
        logits = []
        with torch.inference_mode():
            for start in range(0, len(vision), self.batch_size):
                v = vision[start : start + self.batch_size].to(self.device)
                t = tactile[start : start + self.batch_size].to(self.device)
                logits.append(net(v, t).float().cpu())
        return predict_from_logits(torch.cat(logits))
