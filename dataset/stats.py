"""Dataset statistics: per-channel mean/std (train split), counts per round and surface, forces.

Image statistics are over the train split only, because they are what training normalises with;
counts cover every sample.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable

import numpy as np
from pydantic import BaseModel, Field

from dataset.reader import U8
from schemas.shards import SampleRecord

FORCE_BINS = 20


class ChannelStats(BaseModel):
    mean: list[float] = Field(description="per channel, images scaled to [0, 1]")
    std: list[float]
    pixels: int


class ForceStats(BaseModel):
    count: int
    mean: float
    std: float
    min: float
    max: float
    p05: float
    p50: float
    p95: float
    histogram_edges: list[float]
    histogram_counts: list[int]


class RoundCount(BaseModel):
    round: int
    surface: str
    samples: int
    split: str


class Statistics(BaseModel):
    samples: int
    train_samples: int
    test_samples: int
    imported_samples: int = Field(description="samples without poses or forces")
    camera: ChannelStats | None
    tactile: ChannelStats | None
    rounds: list[RoundCount]
    surfaces: dict[str, int]
    force_n: ForceStats | None


def _r(x: float) -> float:
    # a fixed precision keeps the manifest (and so the version id) stable and readable
    return float(f"{x:.6g}")


class _Moments:
    def __init__(self, channels: int) -> None:
        self.sum = np.zeros(channels, np.float64)
        self.sq = np.zeros(channels, np.float64)
        self.n = 0

    def add(self, image: U8) -> None:
        flat = image.reshape(-1, self.sum.size).astype(np.float32) / np.float32(255.0)
        self.sum += flat.sum(axis=0, dtype=np.float64)
        self.sq += np.square(flat).sum(axis=0, dtype=np.float64)
        self.n += flat.shape[0]

    def result(self) -> ChannelStats | None:
        if self.n == 0:
            return None
        mean = self.sum / self.n
        std = np.sqrt(np.maximum(self.sq / self.n - mean**2, 0.0))
        return ChannelStats(mean=[_r(m) for m in mean], std=[_r(s) for s in std], pixels=self.n)


def compute_statistics(
    items: Iterable[tuple[SampleRecord, U8, U8]], test_rounds: Iterable[int]
) -> Statistics:
    """``items``: (record, camera, tactile) for every sample of the version."""
    test = set(test_rounds)
    camera, tactile = _Moments(1), _Moments(3)
    per_round: Counter[int] = Counter()
    surface_of: dict[int, str] = {}
    surfaces: Counter[str] = Counter()
    forces: list[float] = []
    n = n_train = n_imported = 0
    for record, cam, tac in items:
        n += 1
        per_round[record.round] += 1
        surface_of.setdefault(record.round, record.surface)
        surfaces[record.surface] += 1
        if record.round not in test:
            n_train += 1
            camera.add(cam)
            tactile.add(tac)
        if record.measured:
            forces.append(record.contact_force_n)
        else:
            n_imported += 1
    force = None
    if forces:
        f = np.asarray(forces)
        counts, edges = np.histogram(f, bins=FORCE_BINS)
        force = ForceStats(
            count=f.size,
            mean=_r(f.mean()),
            std=_r(f.std()),
            min=_r(f.min()),
            max=_r(f.max()),
            p05=_r(np.percentile(f, 5)),
            p50=_r(np.percentile(f, 50)),
            p95=_r(np.percentile(f, 95)),
            histogram_edges=[_r(e) for e in edges],
            histogram_counts=[int(c) for c in counts],
        )
    return Statistics(
        samples=n,
        train_samples=n_train,
        test_samples=n - n_train,
        imported_samples=n_imported,
        camera=camera.result(),
        tactile=tactile.result(),
        rounds=[
            RoundCount(
                round=r,
                surface=surface_of[r],
                samples=per_round[r],
                split="test" if r in test else "train",
            )
            for r in sorted(per_round)
        ],
        surfaces=dict(sorted(surfaces.items())),
        force_n=force,
    )
