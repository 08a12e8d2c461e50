"""Procedural paired data that follows the batch contract, for tests and benchmarks.

Each index is a random analytic texture (oriented gratings plus bumps). The vision image is the
texture's height sampled on the pixel grid; the tactile image is a fixed function of the same
height field (its x and y slopes and its smoothed height in the three channels, like a gel lit
from three sides), so the pairing is learnable and retrieval among N pairs has a right answer.
Because the texture is analytic, the rotation dataset evaluates it on rotated coordinates: an
exact rotation with no border to fill.

Deterministic: item i depends only on (seed, i), in any worker and on any rank.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
import numpy.typing as npt
import torch
from torch.utils.data import Dataset

from schemas.training import angle_to_bin
from training.data_contract import PairSample, RotationSample

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Texture:
    freqs: FloatArray  # (K,) cycles per image side
    angles: FloatArray  # (K,) radians
    phases: FloatArray  # (K,)
    amps: FloatArray  # (K,)
    bumps: FloatArray  # (M, 4): x, y, radius, height (image units, centre at 0)

    @classmethod
    def random(cls, rng: np.random.Generator, gratings: int = 3, bumps: int = 3) -> Texture:
        return cls(
            freqs=rng.uniform(1.5, 7.0, gratings),
            angles=rng.uniform(0, math.pi, gratings),
            phases=rng.uniform(0, 2 * math.pi, gratings),
            amps=rng.uniform(0.3, 1.0, gratings),
            bumps=np.column_stack(
                [
                    rng.uniform(-0.4, 0.4, (bumps, 2)),
                    rng.uniform(0.06, 0.2, bumps),
                    rng.uniform(-1.0, 1.0, bumps),
                ]
            ),
        )

    def height(self, x: FloatArray, y: FloatArray) -> FloatArray:
        """Height at image coordinates x, y in [-0.5, 0.5] (y up)."""
        h = np.zeros_like(x)
        for f, a, p, amp in zip(self.freqs, self.angles, self.phases, self.amps, strict=True):
            h += amp * np.sin(2 * math.pi * f * (x * math.cos(a) + y * math.sin(a)) + p)
        for bx, by, r, amp in self.bumps:
            h += 1.5 * amp * np.exp(-((x - bx) ** 2 + (y - by) ** 2) / (2 * r * r))
        return h


def pixel_grid(size: int, angle: float = 0.0, field: float = 1.0) -> tuple[FloatArray, FloatArray]:
    """Texture coordinates of each pixel of an image rotated counter-clockwise by ``angle``,
    covering the central ``field`` of the unit square (1: all of it).

    The rotated image shows at p what the unrotated one shows at R(-angle) p (y up), which is
    what torchvision's ``rotate(img, degrees(angle))`` does to an image.
    """
    c = field * ((np.arange(size) + 0.5) / size - 0.5)
    x, y_down = np.meshgrid(c, c)
    y = -y_down
    cos, sin = math.cos(angle), math.sin(angle)
    return cos * x + sin * y, -sin * x + cos * y


def vision_image(height: FloatArray) -> FloatArray:
    return np.clip(0.5 + 0.18 * height, 0.0, 1.0)


def tactile_image(height: FloatArray) -> FloatArray:
    """Three channels: x slope, y slope, smoothed height, each squashed into [0, 1]."""
    gy, gx = np.gradient(height)
    scale = height.shape[0] / 12.0
    smooth = (
        height
        + np.roll(height, 1, 0)
        + np.roll(height, -1, 0)
        + np.roll(height, 1, 1)
        + np.roll(height, -1, 1)
    ) / 5
    return np.stack(
        [
            0.5 + 0.5 * np.tanh(scale * gx),
            0.5 + 0.5 * np.tanh(-scale * gy),
            np.clip(0.5 + 0.2 * smooth, 0, 1),
        ]
    )


Sample = TypeVar("Sample", PairSample, RotationSample)


class _Procedural(Dataset[Sample]):
    def __init__(self, n: int, size: int = 32, seed: int = 0, delay_s: float = 0.0) -> None:
        if n < 1 or size < 8:
            raise ValueError("need n >= 1 and size >= 8")
        self.n, self.size, self.seed, self.delay_s = n, size, seed, delay_s

    def __len__(self) -> int:
        return self.n

    def _rng(self, index: int) -> np.random.Generator:
        if not 0 <= index < self.n:
            raise IndexError(index)
        if self.delay_s:
            time.sleep(self.delay_s)  # stands in for slow storage in tests
        return np.random.default_rng([self.seed, index])

    @staticmethod
    def _tensor(image: FloatArray) -> torch.Tensor:
        return torch.from_numpy(image.astype(np.float32))


class SyntheticPairs(_Procedural[PairSample]):
    """Aligned (vision, tactile) pairs; ``rotate`` turns the tactile texture by a random angle
    per item (then only rotation-invariant features match, as with the paper's augmentation).
    ``second_view`` adds ``tactile_2``, as the tactile self term's training pairs carry: the
    central 0.65 of the field, turned anew, at two thirds of the side; ``vision_second_view``
    adds ``vision_2`` the same way, for the camera's self term."""

    def __init__(
        self,
        n: int,
        size: int = 32,
        seed: int = 0,
        rotate: bool = False,
        delay_s: float = 0.0,
        second_view: bool = False,
        vision_second_view: bool = False,
    ) -> None:
        super().__init__(n, size, seed, delay_s)
        self.rotate = rotate
        self.second_view = second_view
        self.vision_second_view = vision_second_view

    def __getitem__(self, index: int) -> PairSample:
        rng = self._rng(index)
        texture = Texture.random(rng)
        angle = float(rng.uniform(0, 2 * math.pi)) if self.rotate else 0.0
        vision = vision_image(texture.height(*pixel_grid(self.size)))
        tactile = tactile_image(texture.height(*pixel_grid(self.size, angle)))
        item: PairSample = {"vision": self._tensor(vision[None]), "tactile": self._tensor(tactile)}
        if self.second_view:
            grid = pixel_grid(self.size * 2 // 3, float(rng.uniform(0, 2 * math.pi)), 0.65)
            item["tactile_2"] = self._tensor(tactile_image(texture.height(*grid)))
        if self.vision_second_view:
            grid = pixel_grid(self.size * 2 // 3, float(rng.uniform(0, 2 * math.pi)), 0.65)
            item["vision_2"] = self._tensor(vision_image(texture.height(*grid))[None])
        return item


class SyntheticRotations(_Procedural[RotationSample]):
    """(vision, tactile rotated by a random angle, that angle's bin) per the contract."""

    def __init__(
        self, n: int, n_bins: int = 18, size: int = 32, seed: int = 0, delay_s: float = 0.0
    ) -> None:
        super().__init__(n, size, seed, delay_s)
        self.n_bins = n_bins

    def __getitem__(self, index: int) -> RotationSample:
        rng = self._rng(index)
        texture = Texture.random(rng)
        angle = float(rng.uniform(0, 2 * math.pi))
        vision = vision_image(texture.height(*pixel_grid(self.size)))
        tactile = tactile_image(texture.height(*pixel_grid(self.size, angle)))
        return {
            "vision": self._tensor(vision[None]),
            "tactile": self._tensor(tactile),
            "label": torch.tensor(angle_to_bin(angle, self.n_bins), dtype=torch.int64),
        }
