"""The sim arm, camera and tactile backends: stamping, limits, faults, timing, ground truth."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from hardware.errors import (
    ContactNotFoundError,
    DeviceDisconnectedError,
    NotConnectedError,
    ProtectiveStopError,
    SensorTimeoutError,
    WorkspaceLimitError,
)
from hardware.registry import Rig, make_rig
from hardware.sim.backends import SimArm
from hardware.sim.timing import move_duration, trapezoid_duration
from hardware.sim.world import SimWorld
from schemas.geometry import Pose
from schemas.sim import FaultConfig
from tests.hardware.sim.conftest import rig_config, world_for


def _world(rig: Rig) -> SimWorld:
    world = rig.capabilities.extras["sim_world"]
    assert isinstance(world, SimWorld)
    return world


def _hover_over(rig: Rig, x: float, y: float, yaw: float = 0.0) -> None:
    top = rig.capabilities.ground_truth.surface_height(x, y)  # type: ignore[union-attr]
    rig.arm.move_to(Pose(x=x, y=y, z=top + 0.003, yaw=yaw), 0.25, 1.2)


def test_factories_share_one_world_and_ground_truth(sim_rig: Rig) -> None:
    w = _world(sim_rig)
    assert sim_rig.arm.world is w and sim_rig.camera.world is w  # type: ignore[attr-defined]
    gt = sim_rig.capabilities.ground_truth
    assert gt is not None
    knot = next(f for f in w.surface.features if f.kind == "knot")
    hits = gt.features_under(Pose(x=knot.x, y=knot.y, z=0.0, yaw=0.3), 0.012, 0.016)
    assert any(h.kind == "knot" for h in hits) and any(h.kind == "thread" for h in hits)
    assert all(0 < h.overlap <= 1 for h in hits)
    assert gt.features_under(Pose(x=0.02, y=0.02, z=0.0), 0.012, 0.016) == [] or all(
        h.kind != "knot" for h in gt.features_under(Pose(x=0.02, y=0.02, z=0.0), 0.012, 0.016)
    )
    assert gt.surface_height(knot.x, knot.y) > 0.003  # 3 mm knot on thread on cloth
    # the true camera pose carries a mount error of 0.25-0.5 mm against the calibrated one
    arm_pose = sim_rig.arm.pose()
    calibrated = w.rig.mount.camera_pose_for_tactile(arm_pose)
    error = gt.true_camera_pose().distance_xy(calibrated)
    assert 0.00025 - 1e-9 <= error <= 0.0005 + 1e-9


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_stamping_reaches_force_within_1n(seed: int) -> None:
    rig = make_rig(rig_config("random", seed))
    rig.connect()
    rng = np.random.default_rng(seed)
    for _ in range(4):
        x, y = rng.uniform(0.05, 0.45, 2)
        _hover_over(rig, float(x), float(y), float(rng.uniform(-0.7, 0.7)))
        reading = rig.arm.descend_until_force(20.0, 0.02, 0.5, 0.006)
        assert abs(reading.force_n - 20.0) < 1.0
        assert abs(rig.arm.force() - 20.0) < 1.0
        rig.arm.move_to(rig.arm.pose().with_z(0.03), 0.1, 1.2)


def test_force_grows_monotonically_with_depth() -> None:
    for preset in ("towels", "lump", "blouse_button"):
        w = world_for(preset, 0)
        f = w.surface.features[-1]
        patch = w.contact_patch(f.x, f.y, 0.2)
        zs = np.linspace(patch.top, patch.top - 0.008, 60)
        forces = [patch.force_at(float(z)) for z in zs]
        assert forces[0] == 0.0
        assert all(b >= a for a, b in itertools.pairwise(forces))
        assert forces[-1] > 20.0


def test_about_1mm_indentation_at_20n_on_cloth() -> None:
    w = world_for("shirt_seam", 0)
    patch = w.contact_patch(0.1, 0.1, 0.0)  # plain shirt fabric, away from the seam
    depth = patch.top - patch.solve_height(20.0)
    assert 0.0006 < depth < 1.6e-3


def test_sliding_at_constant_depth_keeps_pad_height(sim_rig: Rig) -> None:
    w = _world(sim_rig)
    thread = next(f for f in w.surface.features if f.kind == "thread")
    assert thread.polyline is not None
    x, y = thread.polyline.at(thread.polyline.length * 0.2)
    _hover_over(sim_rig, x, y)
    sim_rig.arm.descend_until_force(15.0, 0.02, 0.5, 0.006)
    z = sim_rig.arm.pose().z
    before = sim_rig.tactile.read().image
    sim_rig.arm.move_to(Pose(x=x + 0.003, y=y, z=z), 0.01, 0.5)
    assert sim_rig.arm.pose().z == z
    after = sim_rig.tactile.read()
    assert sim_rig.arm.force() > 0.5  # still pressed
    assert not np.array_equal(before, after.image)  # the frame follows the surface


def test_workspace_and_speed_limits_raise_before_moving(sim_rig: Rig) -> None:
    start = sim_rig.arm.pose()
    t0 = sim_rig.arm.now_ns()
    with pytest.raises(WorkspaceLimitError):
        sim_rig.arm.move_to(Pose(x=0.7, y=0.2, z=0.05), 0.25, 1.2)
    with pytest.raises(WorkspaceLimitError):
        sim_rig.arm.move_to(Pose(x=0.2, y=0.2, z=0.05), 1.5, 1.2)  # above the UR5's 1 m/s
    assert sim_rig.arm.pose() == start and sim_rig.arm.now_ns() == t0


def test_contact_not_found_past_max_travel(sim_rig: Rig) -> None:
    sim_rig.arm.move_to(Pose(x=0.25, y=0.25, z=0.05), 0.25, 1.2)
    with pytest.raises(ContactNotFoundError):
        sim_rig.arm.descend_until_force(20.0, 0.02, 0.5, 0.005)
    assert math.isclose(sim_rig.arm.pose().z, 0.045, abs_tol=1e-9)


def test_protective_stop_injected_and_by_force_then_recover(sim_rig: Rig) -> None:
    w = _world(sim_rig)
    _hover_over(sim_rig, 0.2, 0.2)
    w.inject_fault("protective_stop")
    with pytest.raises(ProtectiveStopError):
        sim_rig.arm.descend_until_force(20.0, 0.02, 0.5, 0.006)
    with pytest.raises(ProtectiveStopError):  # stays stopped until recovered
        sim_rig.arm.move_to(sim_rig.arm.pose().with_z(0.03), 0.1, 1.2)
    sim_rig.arm.recover()
    assert abs(sim_rig.arm.descend_until_force(20.0, 0.02, 0.5, 0.006).force_n - 20) < 1
    # pressing 4 mm deeper into cloth is far beyond 60 N: the safety stop
    with pytest.raises(ProtectiveStopError):
        sim_rig.arm.move_to(sim_rig.arm.pose().with_z(sim_rig.arm.pose().z - 0.004), 0.01, 0.5)
    assert 55.0 < w.contact_force(w.tcp) <= 60.5
    sim_rig.arm.recover()
    sim_rig.arm.move_to(sim_rig.arm.pose().with_z(0.03), 0.1, 1.2)


def test_camera_timeout_and_tactile_disconnect_injected(sim_rig: Rig) -> None:
    w = _world(sim_rig)
    w.inject_fault("camera_timeout")
    with pytest.raises(SensorTimeoutError):
        sim_rig.camera.read()
    assert sim_rig.camera.read().image.shape == (256, 256)  # the next read works
    w.inject_fault("tactile_disconnect")
    with pytest.raises(DeviceDisconnectedError):
        sim_rig.tactile.read()
    with pytest.raises(NotConnectedError):
        sim_rig.tactile.read()
    sim_rig.tactile.connect()
    frame = sim_rig.tactile.read()
    assert frame.image.shape == (320, 240, 3) and frame.serial == "SIM0001"
    with pytest.raises(ValueError):
        w.inject_fault("meteor")


def test_configured_fault_probabilities() -> None:
    rig = make_rig(rig_config("random", 0, faults=FaultConfig(camera_timeout_p=1.0)))
    rig.connect()
    with pytest.raises(SensorTimeoutError):
        rig.camera.read()


def test_move_duration_follows_trapezoid(sim_rig: Rig) -> None:
    assert math.isclose(trapezoid_duration(0.2, 0.25, 1.2), 0.2 / 0.25 + 0.25 / 1.2)
    assert math.isclose(trapezoid_duration(0.02, 0.25, 1.2), 2 * math.sqrt(0.02 / 1.2))
    arm = sim_rig.arm
    assert isinstance(arm, SimArm)
    arm.move_to(Pose(x=0.1, y=0.1, z=0.05), 0.25, 1.2)
    for target, v, a in (
        (Pose(x=0.3, y=0.1, z=0.05), 0.25, 1.2),  # cruise reached
        (Pose(x=0.3, y=0.11, z=0.05), 0.25, 1.2),  # triangle
        (Pose(x=0.3, y=0.11, z=0.05, yaw=1.5), 0.25, 1.2),  # yaw-limited
    ):
        start, t0 = arm.pose(), arm.now_ns()
        arm.move_to(target, v, a)
        expected = move_duration(
            target.x - start.x, target.y - start.y, 0.0, target.yaw - start.yaw, v, a,
            arm.world.rig.motion.max_yaw_rate,
        )  # fmt: skip
        # plus the default CB3 controller: command round trip, motion start, arrival check
        assert abs((arm.now_ns() - t0) * 1e-9 - expected - 6 / 125) < 1e-9
    assert math.isclose(expected, 2 * math.sqrt(1.5 / 6.0))  # yaw triangle, 6 rad/s^2


def test_frames_timestamped_on_the_sim_clock_and_fresh(sim_rig: Rig) -> None:
    a = sim_rig.camera.read()
    b = sim_rig.tactile.read()
    assert a.timestamp_ns < b.timestamp_ns <= sim_rig.arm.now_ns()
    assert a.mm_per_px == 0.125 and b.mm_per_px == 0.05


def test_resetter_lays_out_a_new_reproducible_surface() -> None:
    rigs = [make_rig(rig_config("random", 0)) for _ in range(2)]
    descs = [r.capabilities.resetter.lay_out_new_surface(7) for r in rigs]  # type: ignore[union-attr]
    assert descs[0] == descs[1] and "seed 7" in descs[0]
    w = _world(rigs[0])
    assert w.round.seed == 7
