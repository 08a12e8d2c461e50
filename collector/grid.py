"""The paper's jittered 2 cm grid, one plan per round, deterministic from the round's seed.

Each round gets a fresh random offset of the whole grid (so rounds do not sample the same lattice),
uniform +-jitter in x and y and a yaw in [0, yaw_max] per point (against aliasing), and a
serpentine order so consecutive points are neighbours and travel stays short.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from schemas.collector import GridConfig


@dataclass(frozen=True)
class GridPoint:
    index: int  # position in the round's visiting order
    row: int
    col: int
    planned_x: float  # lattice point before jitter
    planned_y: float
    x: float  # where the camera is centred
    y: float
    yaw: float
    jitter_x: float
    jitter_y: float


def round_seed(base_seed: int, round_index: int) -> int:
    """A well-mixed 32-bit seed per round, stable across versions of numpy."""
    state = np.random.SeedSequence([base_seed, round_index]).generate_state(1, dtype=np.uint32)
    return int(state[0])


def plan_round(grid: GridConfig, seed: int) -> list[GridPoint]:
    """All grid points of one round in visiting order."""
    rng = np.random.default_rng(seed)
    x0, x1, y0, y1 = grid.region
    x0, x1, y0, y1 = x0 + grid.margin_m, x1 - grid.margin_m, y0 + grid.margin_m, y1 - grid.margin_m
    offset_x, offset_y = rng.uniform(0.0, grid.spacing_m, size=2)
    xs = np.arange(x0 + offset_x, x1 + 1e-9, grid.spacing_m)
    ys = np.arange(y0 + offset_y, y1 + 1e-9, grid.spacing_m)
    if len(xs) == 0 or len(ys) == 0:
        return []
    n = len(xs) * len(ys)
    jitter = rng.uniform(-grid.jitter_m, grid.jitter_m, size=(n, 2))
    yaws = rng.uniform(0.0, grid.yaw_max_rad, size=n)
    points: list[GridPoint] = []
    for row, y in enumerate(ys):
        cols = range(len(xs)) if row % 2 == 0 else range(len(xs) - 1, -1, -1)
        for col in cols:
            k = len(points)
            # clipping keeps the camera window on the surface; the jitter stays as recorded
            jx = float(np.clip(xs[col] + jitter[k, 0], x0, x1) - xs[col])
            jy = float(np.clip(y + jitter[k, 1], y0, y1) - y)
            points.append(
                GridPoint(
                    index=k,
                    row=row,
                    col=col,
                    planned_x=float(xs[col]),
                    planned_y=float(y),
                    x=float(xs[col]) + jx,
                    y=float(y) + jy,
                    yaw=float(yaws[k]),
                    jitter_x=jx,
                    jitter_y=jy,
                )
            )
    return points
