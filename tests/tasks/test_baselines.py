"""The paper's baselines on rendered sim frames: contact ellipse direction, the L2 detector."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from hardware.sim.procedural import Polyline
from hardware.sim.surface import Seam, Strand
from hardware.sim.world import SimWorld
from schemas.geometry import Pose
from tasks.baselines import (
    DEFAULT_DIFF_THRESHOLD,
    EllipseFollower,
    ImageDiffAnomalyDetector,
    contact_ellipse,
)
from tasks.scene import scene_rig_config


def _world(preset: str, seed: int) -> SimWorld:
    return SimWorld(scene_rig_config(preset, seed))


def _line(world: SimWorld) -> Polyline:
    obj = next(o for o in world.surface.objects if isinstance(o, Strand | Seam))
    return obj.line


def _tangent(line: Polyline, s: float) -> float:
    (x0, y0), (x1, y1) = line.at(s - 0.0005), line.at(s + 0.0005)
    return math.atan2(y1 - y0, x1 - x0)


def _stamp(world: SimWorld, x: float, y: float, yaw: float = 0.0) -> np.ndarray:
    z = world.pad_height_for_force(x, y, yaw, 20.0)
    img, force = world.render_tactile(Pose(x=x, y=y, z=z, yaw=yaw))
    assert abs(force - 20.0) < 0.1
    return img


def _axis_error(a: float, b: float) -> float:
    """Angle between two undirected axes, radians in [0, pi/2]."""
    return abs((a - b + math.pi / 2) % math.pi - math.pi / 2)


# --- contact ellipse --------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("preset", "seed", "fraction"),
    [("s_cable", 0, 0.5), ("s_cable", 1, 0.5), ("shirt_seam", 1, 0.3)],
)
def test_ellipse_recovers_ridge_direction_at_several_yaws(
    preset: str, seed: int, fraction: float
) -> None:
    world = _world(preset, seed)
    line = _line(world)
    s = line.length * fraction
    x, y = line.at(s)
    found = 0
    for yaw in (0.0, 0.6, 1.3, 2.2):
        ellipse = contact_ellipse(_stamp(world, x, y, yaw), world.round.tactile_background)
        if ellipse is None:
            # PyTouch's own limit: a contact band running straight across the frame along the
            # pixel grid has a boundary CHAIN_APPROX_SIMPLE compresses below its 100 points
            continue
        found += 1
        expected = (_tangent(line, s) - yaw) % math.pi  # the ridge in the tool frame
        error = math.degrees(_axis_error(ellipse.tool_direction, expected))
        assert error < 15.0, f"yaw {yaw}: major axis off by {error:.1f} degrees"
        assert ellipse.axes[0] >= ellipse.axes[1] and ellipse.elongation > 0.5
    assert found >= 3


def test_ellipse_none_without_contact() -> None:
    world = _world("s_cable", 0)
    img, force = world.render_tactile(Pose(x=0.25, y=0.25, z=0.05))
    assert force == 0.0
    assert contact_ellipse(img, world.round.tactile_background) is None
    with pytest.raises(ValueError, match="must be equal"):
        contact_ellipse(img, world.round.tactile_background[:100])


def test_image_and_tool_frame_directions() -> None:
    """An elongated blob from lower left to upper right: +45 degrees in the tool frame (rows run
    along tool -y), -45 degrees (i.e. 135) in the image frame (atan2(d_row, d_column))."""
    background = np.full((320, 240, 3), 100, np.uint8)
    target = background.copy()
    cv2.ellipse(target, (120, 180), (110, 30), -45.0, 0, 360, (200, 200, 200), thickness=-1)
    ellipse = contact_ellipse(target, background)
    assert ellipse is not None
    assert math.degrees(ellipse.major_axis_direction) == pytest.approx(135.0, abs=3.0)
    assert math.degrees(ellipse.tool_direction) == pytest.approx(45.0, abs=3.0)
    assert ellipse.centre == pytest.approx((120.0, 180.0), abs=5.0)


def test_a_ring_shaped_contact_fits_its_hole_as_pytouch_does() -> None:
    """PyTouch lists contours with RETR_LIST, which gives a ring's hole before its outline:
    the first contour of more than 100 points, and so the fitted ellipse, is the hole's."""
    background = np.full((320, 240, 3), 100, np.uint8)
    target = background.copy()
    cv2.circle(target, (120, 160), 110, (200, 200, 200), thickness=-1)
    cv2.circle(target, (120, 160), 65, (100, 100, 100), thickness=-1)  # the hole
    ellipse = contact_ellipse(target, background)
    assert ellipse is not None
    assert ellipse.centre == pytest.approx((120.0, 160.0), abs=3.0)
    assert max(ellipse.axes) < 130  # the hole's diameter after blur and erosion, not ~250


def test_ellipse_follower_keeps_the_sign_and_reports_lost_contact() -> None:
    world = _world("s_cable", 1)
    line = _line(world)
    yaw = 0.6
    start = line.length * 0.45
    ahead = _tangent(line, start) - yaw  # tool frame, along increasing arc length
    follower = EllipseFollower(initial_heading=ahead + 0.3)
    for s in np.linspace(start, start + 0.01, 4):
        x, y = line.at(float(s))
        command = follower.update(_stamp(world, x, y, yaw), world.round.tactile_background)
        assert command is not None and command.lateral == 0.0
        signed = abs(
            math.remainder(command.heading - (_tangent(line, float(s)) - yaw), 2 * math.pi)
        )
        assert math.degrees(signed) < 15.0  # the direction, not just the axis
    backwards = EllipseFollower(initial_heading=ahead + math.pi)
    x, y = line.at(start)
    command = backwards.update(_stamp(world, x, y, yaw), world.round.tactile_background)
    assert command is not None
    assert math.degrees(abs(math.remainder(command.heading - ahead, 2 * math.pi))) > 165.0
    off, _ = world.render_tactile(Pose(x=0.25, y=0.25, z=0.05))
    assert follower.update(off, world.round.tactile_background) is None
    assert follower.last_ellipse is None


# --- image-difference anomaly detection -------------------------------------------------------


def test_image_diff_fires_on_a_planted_change_not_on_noise() -> None:
    world = _world("s_cable", 0)
    off = [world.render_tactile(Pose(x=0.25, y=0.25, z=0.05))[0] for _ in range(120)]
    quiet = ImageDiffAnomalyDetector()
    assert not any(quiet.update(f).stop for f in off)
    line = _line(world)
    x, y = line.at(line.length / 2)
    pressed = [_stamp(world, x, y) for _ in range(30)]
    detector = ImageDiffAnomalyDetector()
    decisions = [detector.update(f) for f in off[:60] + pressed]
    assert all(d.state == "warmup" for d in decisions[:40])
    assert decisions[60].state == "candidate" and decisions[60].score > DEFAULT_DIFF_THRESHOLD
    stop = next(i for i, d in enumerate(decisions) if d.stop)
    assert stop == 60 + 20


def test_image_diff_stops_on_a_3mm_knot_while_sliding_along_the_thread() -> None:
    world = _world("knot_3mm", 1)
    strand = next(o for o in world.surface.objects if isinstance(o, Strand))
    knot = strand.knots[0][0]
    detector = ImageDiffAnomalyDetector()
    s, stop = knot - 0.05, None
    while s < knot + 0.03:  # 1 mm per reading, 0.2 mm while confirming
        decision = detector.update(_stamp(world, *strand.line.at(s)))
        if decision.stop:
            stop = s
            break
        s += 0.001 * decision.speed_factor
    assert stop is not None and abs(stop - knot) < 0.006  # the knot still in the 12 mm view


def test_image_diff_calibration_sits_above_the_normal_stream() -> None:
    world = _world("s_cable", 0)
    off = [world.render_tactile(Pose(x=0.25, y=0.25, z=0.05))[0] for _ in range(60)]
    scores = ImageDiffAnomalyDetector.scores(off, history=20)
    assert len(scores) == 40 and max(scores) < 0.02  # sensor noise only
    detector = ImageDiffAnomalyDetector.calibrate(off, history=20, margin=1.5)
    assert detector.threshold == pytest.approx(1.5 * max(scores))
    with pytest.raises(ValueError, match="more than 20"):
        ImageDiffAnomalyDetector.calibrate(off[:20], history=20)
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        ImageDiffAnomalyDetector().update(off[0][..., 0])
