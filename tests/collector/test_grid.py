import itertools
import math

import numpy as np
import pytest

from collector.grid import plan_round, round_seed
from schemas.collector import GridConfig


def test_plan_is_deterministic_and_rounds_differ() -> None:
    grid = GridConfig()
    a = plan_round(grid, round_seed(7, 0))
    b = plan_round(grid, round_seed(7, 0))
    c = plan_round(grid, round_seed(7, 1))
    assert a == b
    assert [(p.planned_x, p.planned_y) for p in a] != [(p.planned_x, p.planned_y) for p in c]


def test_two_cm_lattice_with_bounded_jitter_and_yaw() -> None:
    grid = GridConfig()
    points = plan_round(grid, 123)
    xs = sorted({round(p.planned_x, 9) for p in points})
    assert np.allclose(np.diff(xs), 0.02)
    jitter = np.array([[p.jitter_x, p.jitter_y] for p in points])
    assert np.all(np.abs(jitter) <= 0.01 + 1e-12)
    assert jitter.std() > 0.003  # really jittered, not only clipped to zero
    yaws = np.array([p.yaw for p in points])
    assert yaws.min() >= 0 and yaws.max() <= math.radians(45)
    x0, x1, y0, y1 = grid.region
    for p in points:
        assert x0 + grid.margin_m - 1e-9 <= p.x <= x1 - grid.margin_m + 1e-9
        assert y0 + grid.margin_m - 1e-9 <= p.y <= y1 - grid.margin_m + 1e-9


def test_serpentine_order_keeps_travel_short() -> None:
    grid = GridConfig(jitter_m=0.0)
    points = plan_round(grid, 5)
    steps = [
        math.hypot(b.planned_x - a.planned_x, b.planned_y - a.planned_y)
        for a, b in itertools.pairwise(points)
    ]
    # every step goes to a lattice neighbour: along the row, or up one row at the row's end
    assert max(steps) == pytest.approx(0.02, abs=1e-9)
    assert [p.index for p in points] == list(range(len(points)))


def test_region_validation_reads_like_a_sentence() -> None:
    with pytest.raises(ValueError, match="x_min < x_max"):
        GridConfig(region=(0.3, 0.1, 0.0, 0.5))
