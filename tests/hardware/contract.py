"""The interface contract every Arm, Camera and TactileSensor backend must honour.

Each check drives a device through the abstract interface of :mod:`hardware.base` only, so the
same checks run against the real drivers (on fakes of their vendor libraries) and against the
simulated rig; ``tests/hardware/test_contract.py`` parametrises them over both.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
import pytest

from hardware.base import Arm, Camera, ContactReading, Device, TactileSensor
from hardware.errors import NotConnectedError, WorkspaceLimitError
from schemas.geometry import Pose
from schemas.rig import RigConfig

D = TypeVar("D", bound=Device)


# --- lifecycle (every device) -----------------------------------------------------------------


def check_lifecycle(make: Callable[[], D], use: Callable[[D], object]) -> None:
    """Use before connect raises; connect/disconnect are idempotent; context manager works."""
    device = make()
    assert not device.is_connected
    with pytest.raises(NotConnectedError):
        use(device)
    device.connect()
    device.connect()  # idempotent
    assert device.is_connected
    use(device)
    device.disconnect()
    device.disconnect()  # idempotent
    assert not device.is_connected
    with pytest.raises(NotConnectedError):
        use(device)
    device.connect()  # a disconnected device can be connected again
    use(device)
    device.disconnect()

    with make() as managed:
        assert managed.is_connected
        use(managed)
    assert not managed.is_connected

    failing = make()
    with pytest.raises(RuntimeError, match="inside the block"), failing:
        raise RuntimeError("inside the block")
    assert not failing.is_connected  # disconnected on the way out of an error too


# --- arms -------------------------------------------------------------------------------------


@dataclass
class ArmUnderTest:
    arm: Arm  # connected
    rig: RigConfig
    surface_height: Callable[[float, float], float]  # top of what lies at (x, y)


def _close(a: Pose, b: Pose, pos_tol: float = 1e-3, yaw_tol: float = 0.01) -> bool:
    dyaw = math.atan2(math.sin(a.yaw - b.yaw), math.cos(a.yaw - b.yaw))
    return math.dist((a.x, a.y, a.z), (b.x, b.y, b.z)) <= pos_tol and abs(dyaw) <= yaw_tol


def _inside(rig: RigConfig, fx: float = 0.5, fy: float = 0.5, z: float = 0.05) -> Pose:
    ws = rig.workspace
    return Pose(
        x=ws.x_min + fx * (ws.x_max - ws.x_min), y=ws.y_min + fy * (ws.y_max - ws.y_min), z=z
    )


def check_arm_readings(t: ArmUnderTest) -> None:
    pose = t.arm.pose()
    assert all(math.isfinite(v) for v in (pose.x, pose.y, pose.z, pose.yaw))
    assert math.isfinite(t.arm.force())
    t0 = t.arm.now_ns()
    t.arm.wait(0.01)
    t1 = t.arm.now_ns()
    assert isinstance(t0, int) and isinstance(t1, int)
    assert t1 - t0 >= 9_000_000  # waited about 10 ms on the rig clock


def check_arm_moves(t: ArmUnderTest) -> None:
    m = t.rig.motion
    for target in (
        _inside(t.rig, 0.4, 0.6, 0.05).model_copy(update={"yaw": 0.3}),
        _inside(t.rig, 0.6, 0.4, 0.04).model_copy(update={"yaw": -0.4}),
    ):
        t.arm.move_to(target, m.travel_speed, m.travel_accel)
        assert _close(t.arm.pose(), target), (t.arm.pose(), target)


def check_arm_workspace_limits(t: ArmUnderTest) -> None:
    m, ws = t.rig.motion, t.rig.workspace
    t.arm.move_to(_inside(t.rig), m.travel_speed, m.travel_accel)
    before = t.arm.pose()
    outside = [
        Pose(x=ws.x_max + 0.01, y=before.y, z=before.z),
        Pose(x=ws.x_min - 0.01, y=before.y, z=before.z),
        Pose(x=before.x, y=ws.y_max + 0.01, z=before.z),
        Pose(x=before.x, y=ws.y_min - 0.01, z=before.z),
        Pose(x=before.x, y=before.y, z=ws.z_min - 0.01),
        Pose(x=before.x, y=before.y, z=ws.z_max + 0.01),
    ]
    for target in outside:
        with pytest.raises(WorkspaceLimitError):
            t.arm.move_to(target, m.travel_speed, m.travel_accel)
        assert _close(t.arm.pose(), before, 1e-4), "the arm moved for a refused target"
    with pytest.raises(WorkspaceLimitError):  # faster than the UR5 can go
        t.arm.move_to(_inside(t.rig, 0.45), 5.0, m.travel_accel)
    assert _close(t.arm.pose(), before, 1e-4)


def check_guarded_descent(t: ArmUnderTest) -> ContactReading:
    """Stamp from hover height to the configured force, within its tolerance."""
    m, stamp = t.rig.motion, t.rig.stamp
    spot = _inside(t.rig, 0.5, 0.5)
    top = t.surface_height(spot.x, spot.y)
    hover = spot.with_z(top + stamp.hover_height)
    t.arm.move_to(hover.with_z(top + stamp.camera_height), m.travel_speed, m.travel_accel)
    t.arm.move_to(hover, m.approach_speed, m.travel_accel)
    reading = t.arm.descend_until_force(
        stamp.force_n, m.descent_speed, m.descent_accel, hover.z - t.rig.workspace.z_min
    )
    assert isinstance(reading, ContactReading)
    assert abs(reading.force_n - stamp.force_n) <= stamp.force_tolerance_n, reading
    assert reading.pose.z < hover.z
    assert reading.pose.distance_xy(hover) < 1e-3
    assert reading.timestamp_ns > 0
    t.arm.wait(stamp.settle_s)
    assert abs(t.arm.force() - stamp.force_n) <= 2 * stamp.force_tolerance_n  # still pressing
    t.arm.move_to(hover.with_z(top + stamp.camera_height), m.approach_speed, m.travel_accel)
    return reading


# --- cameras and tactile sensors ----------------------------------------------------------------


def check_camera_reads(camera: Camera, n: int = 3) -> None:
    frames = [camera.read() for _ in range(n)]
    for frame in frames:
        assert frame.image.dtype == np.uint8
        assert frame.image.ndim == 2
        assert frame.image.shape[0] == frame.image.shape[1]  # a square crop
        assert frame.mm_per_px > 0
    stamps = [f.timestamp_ns for f in frames]
    assert all(b > a for a, b in itertools.pairwise(stamps)), stamps


def check_tactile_reads(sensor: TactileSensor, n: int = 3) -> None:
    assert sensor.serial
    frames = [sensor.read() for _ in range(n)]
    for frame in frames:
        assert frame.image.dtype == np.uint8
        assert frame.image.shape == (320, 240, 3)
        assert frame.mm_per_px > 0
        assert frame.serial == sensor.serial
    stamps = [f.timestamp_ns for f in frames]
    assert all(b > a for a, b in itertools.pairwise(stamps)), stamps
    background = sensor.read_background(3)
    assert background.image.shape == (320, 240, 3)
    assert background.timestamp_ns > stamps[-1]
