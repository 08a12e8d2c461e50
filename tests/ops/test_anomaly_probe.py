"""``ops/bench/anomaly_probe.py``: the presses along a trial's path, the confirmed figure."""

from __future__ import annotations

import numpy as np
import pytest
from anomaly_probe import STEP_M, lowest_confirmation_median, path_points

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


def test_path_points_at_a_finer_step_keep_the_arc_exact() -> None:
    setup = TaskSetup(task="anomaly", start=(0.0, 0.0), path=[(0.001, 0.0)])
    arcs = [s for _, _, s in path_points(setup, 0.0002)]
    assert arcs == pytest.approx([0.0, 0.0002, 0.0004, 0.0006, 0.0008, 0.001])


def test_the_confirmed_figure_is_the_lowest_median_of_a_confirmation_run() -> None:
    # one deep dip among high scores: a single low reading never survives a median of three
    dip = np.array([0.9, 0.9, -0.5, 0.9, 0.9, 0.9], np.float32)
    assert lowest_confirmation_median(dip, 3) == pytest.approx(0.9)
    # a lasting fall does: the best window is the three lowest in a row
    fall = np.array([0.9, 0.4, 0.2, 0.1, 0.3, 0.9], np.float32)
    assert lowest_confirmation_median(fall, 3) == pytest.approx(0.2)
    assert lowest_confirmation_median(fall[:2], 3) == float("inf")
