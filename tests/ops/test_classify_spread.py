"""The statistics that ``ops/bench/classify_spread.py`` reports (BENCHMARKS.md's Table IV
diagnostics), on point sets whose answers are known by construction."""

from __future__ import annotations

import math

import numpy as np
import pytest
from classify_spread import (
    PAIRING_K,
    TowelPresses,
    between_share,
    facing_light,
    gap_line,
    knn_accuracy,
    main,
    towel_report,
)

from hardware.sim.camera import LIGHT_AZIMUTH
from hardware.sim.procedural import SinusoidSum
from hardware.sim.surface import Towel

F32 = np.float32


def _clusters(per_class: int, rng: np.random.Generator) -> tuple[np.ndarray, list[str]]:
    """Unit vectors near three orthogonal directions, one a class."""
    rows, labels = [], []
    for i, name in enumerate(("corner", "edge", "interior")):
        centre = np.eye(3, dtype=F32)[i]
        pts = centre + 0.05 * rng.standard_normal((per_class, 3)).astype(F32)
        rows.append(pts / np.linalg.norm(pts, axis=1, keepdims=True))
        labels += [name] * per_class
    return np.concatenate(rows).astype(F32), labels


def test_knn_accuracy_counts_each_class_on_its_own() -> None:
    rng = np.random.default_rng(0)
    canon, canon_l = _clusters(PAIRING_K + 1, rng)
    queries, query_l = _clusters(4, rng)
    assert knn_accuracy(queries, query_l, canon, canon_l) == {
        "corner": 100.0,
        "edge": 100.0,
        "interior": 100.0,
        "overall": 100.0,
    }
    # every edge query placed on the corners' cluster: edges all wrong, the rest untouched
    moved = queries.copy()
    moved[np.asarray(query_l) == "edge"] = queries[np.asarray(query_l) == "corner"]
    result = knn_accuracy(moved, query_l, canon, canon_l)
    assert result["edge"] == 0.0
    assert result["corner"] == result["interior"] == 100.0
    assert result["overall"] == pytest.approx(200.0 / 3)


def test_between_share_is_one_for_pure_groups_and_zero_for_equal_means() -> None:
    groups = np.asarray([0, 0, 1, 1, 2, 2], np.int64)
    share, noise = between_share(np.asarray([1, 1, 2, 2, 5, 5], F32), groups)
    assert share == pytest.approx(1.0)
    assert noise == pytest.approx(2 / 5)
    share, _ = between_share(np.asarray([0, 2, 0, 2, 0, 2], F32), groups)
    assert share == pytest.approx(0.0)


def test_gap_line_measures_a_known_shift_along_the_camera_axis() -> None:
    # camera corners at (1, 0, 0), edges at (0, 1, 0): the axis is (1, -1, 0); the tactile
    # points are the camera's moved by 0.3 of that axis
    vision = np.asarray([[1, 0, 0], [1, 0, 0], [0, 1, 0], [0, 1, 0]], F32)
    labels = ["corner", "corner", "edge", "edge"]
    tactile = vision + 0.3 * np.asarray([1, -1, 0], F32)
    line = gap_line(tactile, vision, labels)
    assert f"gap |mean tactile - mean vision| {0.3 * math.sqrt(2):.3f}" in line
    assert "the two axes' cosine +1.000" in line
    assert "the gap along the vision axis +0.30 of its length" in line


def test_towel_report_gives_d_prime_and_the_offset_in_axis_lengths() -> None:
    # along e1 the camera's corners sit at 1 +- 0.5 and its edges at 0 +- 0.5: axis 1 long,
    # each class's sd half of it (d' 2); the tactile points sit 0.2-0.4 further along
    vision = np.zeros((8, 3), F32)
    vision[:, 0] = [0.5, 1.5, 0.5, 1.5, -0.5, 0.5, -0.5, 0.5]
    labels = np.asarray(["corner"] * 4 + ["edge"] * 4)
    offset = np.asarray([0.2, 0.4, 0.2, 0.4] * 2, F32)
    tactile = vision.copy()
    tactile[:, 0] += offset
    presses = TowelPresses(
        tactile=tactile,
        vision=vision,
        labels=labels,
        scene=np.asarray([0, 0, 1, 1] * 2, np.int64),
        towel=np.asarray([0, 1, 2, 3] * 2, np.int64),
        properties={"albedo": offset * 2.0},
    )
    lines = towel_report(presses)
    assert lines[0] == "towels: 2 scenes, 8 corner and edge presses"
    assert "camera: corner-minus-edge axis 1.000 long" in lines[1]
    assert "(d' 2.00)" in lines[1]
    assert "corner: tactile minus camera along the camera's axis +0.30 (sd 0.10)" in lines[3]
    # the offset alternates within each scene: none of it lies between scenes, all of it
    # between towels (one point each), and it follows the albedo exactly
    assert "scenes 0.00 (noise 0.33)" in lines[3]
    assert "towels 1.00 (noise 1.00)" in lines[3]
    assert "albedo +1.00" in lines[3]


def _towel(yaw: float) -> Towel:
    flat = SinusoidSum(kx=(), ky=(), phase=(), amp=())
    return Towel(
        id=0, x0=0.0, y0=0.0, yaw=yaw, half_u=0.2, half_v=0.1, texture="terry", period=0.002,
        amplitude=0.0005, thickness=0.004, albedo=0.6, stiffness=1.0, undulation=flat,
    )  # fmt: skip


def test_facing_light_reads_the_nearest_sides_outward_normal() -> None:
    towel = _towel(0.0)
    # near the +u side (outward normal at azimuth 0), then the +v side (at 90 degrees)
    assert facing_light(towel, 0.19, 0.0) == pytest.approx(math.cos(LIGHT_AZIMUTH))
    assert facing_light(towel, 0.0, 0.09) == pytest.approx(math.cos(math.pi / 2 - LIGHT_AZIMUTH))
    # turned so that the +v side faces the light
    turned = _towel(LIGHT_AZIMUTH - math.pi / 2)
    x, y = 0.09 * math.cos(LIGHT_AZIMUTH), 0.09 * math.sin(LIGHT_AZIMUTH)
    assert facing_light(turned, x, y) == pytest.approx(1.0)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--centred"], "--centred centres the pairings: give --pairings too"),
        (["--train-gap", "centre"], "--train-gap reads the checkpoint's training pairs"),
        (["--seeds", "0"], "--seeds must be >= 1"),
    ],
)
def test_bad_flags_are_refused_in_one_line(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["--registry", "unused", *argv])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err
