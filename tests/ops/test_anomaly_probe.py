"""``ops/bench/anomaly_probe.py``: the presses it places along a trial's path."""

from __future__ import annotations

import pytest
from anomaly_probe import STEP_M, path_points

from tasks.sliding import TaskSetup


def test_path_points_are_evenly_spaced_along_the_whole_polyline() -> None:
    # 5 mm along x, then 5.5 mm along y: a press every 2 mm of arc, across the bend
    setup = TaskSetup(task="anomaly", start=(0.0, 0.0), path=[(0.005, 0.0), (0.005, 0.0055)])
    points = path_points(setup)
    arcs = [s for _, _, s in points]
    assert arcs == pytest.approx([0.0, 0.002, 0.004, 0.006, 0.008, 0.010])
    # the press after the bend lies 1 mm up the second leg, not at its start
    assert points[3][:2] == pytest.approx((0.005, 0.001))
    for x, y, s in points:
        along = x if s <= 0.005 else 0.005 + y
        assert along == pytest.approx(s)


def test_a_path_shorter_than_a_step_gets_its_start_only() -> None:
    setup = TaskSetup(task="anomaly", start=(0.1, 0.2), path=[(0.1, 0.2 + STEP_M / 2)])
    assert path_points(setup) == [(0.1, 0.2, 0.0)]
