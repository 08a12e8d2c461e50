"""The UR5 driver against fakes of ur_rtde (see tests/hardware/fakes.py)."""

from __future__ import annotations

import itertools
import math
import os

import pytest

from hardware.base import ContactReading
from hardware.errors import (
    ContactNotFoundError,
    DeviceDisconnectedError,
    HardwareError,
    NotConnectedError,
    ProtectiveStopError,
    WorkspaceLimitError,
)
from hardware.registry import RigContext
from hardware.ur5 import (
    ForceLimitError,
    UR5Arm,
    UR5CommandError,
    approach_speed,
    base_to_workspace,
    make_ur5_arm,
    rotvec_to_matrix,
    tool_tilt,
    workspace_to_base,
)
from schemas.geometry import Pose
from schemas.hardware import UR5Config
from schemas.rig import RigConfig
from tests.hardware.fakes import FakeClock, FakeRTDEBackend, FakeUR5

ORIGIN = (0.3, -0.25, 0.05)  # the fake's surface (base z 0.05) is the workspace table top


def make_rig_config(**ur5: object) -> RigConfig:
    arm = UR5Config.model_validate({"host": "ur5.fake", "workspace_origin": ORIGIN, **ur5})
    return RigConfig(arm=arm)


def make_arm(robot: FakeUR5 | None = None, **ur5: object) -> tuple[UR5Arm, FakeUR5, RigConfig]:
    clock = robot.clock if robot is not None else FakeClock()
    robot = robot or FakeUR5(clock=clock)
    rig = make_rig_config(**ur5)
    assert isinstance(rig.arm, UR5Config)
    arm = UR5Arm(rig.arm, rig, backend=FakeRTDEBackend(robot), clock=clock)
    return arm, robot, rig


def hover(arm: UR5Arm, rig: RigConfig, z: float = 0.003) -> None:
    arm.move_to(
        Pose(x=0.2, y=0.2, z=z, yaw=0.3), rig.motion.approach_speed, rig.motion.travel_accel
    )


def descend(arm: UR5Arm, rig: RigConfig, max_travel: float = 0.006) -> ContactReading:
    return arm.descend_until_force(
        rig.stamp.force_n, rig.motion.descent_speed, rig.motion.descent_accel, max_travel
    )


# --- frames -----------------------------------------------------------------------------------


@pytest.mark.parametrize("yaw", [0.0, 0.3, -0.7, math.pi / 2, 2.5, -math.pi + 1e-6, math.pi])
def test_pose_conversion_round_trip(yaw: float) -> None:
    pose = Pose(x=0.12, y=0.34, z=0.05, yaw=yaw)
    tcp = workspace_to_base(pose, ORIGIN)
    back = base_to_workspace(tcp, ORIGIN)
    assert (back.x, back.y, back.z) == pytest.approx((pose.x, pose.y, pose.z), abs=1e-12)
    assert math.atan2(math.sin(back.yaw - yaw), math.cos(back.yaw - yaw)) == pytest.approx(
        0, abs=1e-9
    )
    # The equivalent rotation vector the controller may report instead gives the same pose.
    flipped = base_to_workspace([*tcp[:3], *(-v for v in tcp[3:])], ORIGIN)
    assert flipped.yaw == pytest.approx(back.yaw, abs=1e-9)
    assert tool_tilt(tcp) == pytest.approx(0.0, abs=1e-7)


def test_conversion_is_tool_straight_down_with_yaw() -> None:
    tcp = workspace_to_base(Pose(x=0.0, y=0.0, z=0.0, yaw=math.pi / 2), ORIGIN)
    assert tcp[:3] == pytest.approx(list(ORIGIN))
    rot = rotvec_to_matrix(tcp[3:])
    assert rot[:, 2] == pytest.approx([0, 0, -1], abs=1e-12)  # optical axis down
    assert rot[:, 0] == pytest.approx([0, 1, 0], abs=1e-12)  # tool x along workspace +y


# --- lifecycle and readings -------------------------------------------------------------------


def test_use_before_connect_raises() -> None:
    arm, robot, _ = make_arm()
    with pytest.raises(NotConnectedError):
        arm.pose()
    assert robot.commands == []


def test_unreachable_host_is_disconnected_error() -> None:
    rig = make_rig_config()
    assert isinstance(rig.arm, UR5Config)
    backend = FakeRTDEBackend(FakeUR5(clock=FakeClock()))
    backend.unreachable = True
    with pytest.raises(DeviceDisconnectedError, match="cannot reach"):
        UR5Arm(rig.arm, rig, backend=backend, clock=FakeClock()).connect()


def test_pose_is_in_workspace_frame() -> None:
    arm, robot, _ = make_arm()
    with arm:
        p = arm.pose()
    assert (p.x, p.y, p.z) == pytest.approx(
        (
            robot.position[0] - ORIGIN[0],
            robot.position[1] - ORIGIN[1],
            robot.position[2] - ORIGIN[2],
        )
    )
    assert p.yaw == pytest.approx(0.0, abs=1e-9)


def test_move_to_arrives() -> None:
    arm, robot, rig = make_arm()
    with arm:
        target = Pose(x=0.1, y=0.4, z=0.02, yaw=-0.5)
        arm.move_to(target, rig.motion.travel_speed, rig.motion.travel_accel)
        got = arm.pose()
        names = [name for name, _ in robot.commands]
    assert (got.x, got.y, got.z) == pytest.approx((target.x, target.y, target.z), abs=2e-4)
    assert got.yaw == pytest.approx(target.yaw, abs=2e-3)
    assert names == ["moveL"]
    assert robot.commands[0][1][3] is True  # asynchronous, so stops are seen while moving


# --- guarded descent --------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("stiffness", "noise"),
    [(10_000.0, 0.0), (10_000.0, 0.3), (20_000.0, 0.3), (4_000.0, 0.0), (100_000.0, 0.3)],
)
def test_guarded_descent_stops_at_force(stiffness: float, noise: float) -> None:
    clock = FakeClock()
    robot = FakeUR5(clock=clock, stiffness_n_per_m=stiffness, noise_n=noise)
    arm, robot, rig = make_arm(robot)
    with arm:
        hover(arm, rig)
        reading = descend(arm, rig, max_travel=0.008)
        commands = [name for name, _ in robot.commands]
    target = rig.stamp.force_n
    assert reading.force_n == pytest.approx(target, abs=rig.stamp.force_tolerance_n)
    assert robot.true_force() == pytest.approx(target, abs=rig.stamp.force_tolerance_n)
    assert reading.pose.z < 0.0
    # zeroed off contact before moving down, stopped with speedStop at the end
    assert commands.index("zeroFtSensor") < commands.index("speedL")
    assert commands[-1] == "speedStop"
    assert robot.velocity == pytest.approx([0, 0, 0], abs=1e-9)


def test_guarded_descent_approaches_in_proportion_to_the_force_left() -> None:
    """Once in contact the speed follows the remaining force error and the stiffness seen so
    far (approach_speed): it only ever slows, and the stamp lands within tolerance."""
    clock = FakeClock()
    robot = FakeUR5(clock=clock, stiffness_n_per_m=20_000.0, noise_n=0.3)
    arm, robot, rig = make_arm(robot)
    with arm:
        hover(arm, rig)
        reading = descend(arm, rig, max_travel=0.008)
        speeds = [-float(args[0][2]) for name, args in robot.commands if name == "speedL"]  # type: ignore[index]
    assert reading.force_n == pytest.approx(rig.stamp.force_n, abs=rig.stamp.force_tolerance_n)
    # fast, then never faster again as the force nears the target
    assert speeds[0] == rig.motion.descent_speed and len(speeds) >= 2
    assert all(b <= a for a, b in itertools.pairwise(speeds))
    assert approach_speed(20_000.0, 10.0, 0.02, 0.008) > approach_speed(20_000.0, 1.0, 0.02, 0.008)


def test_guarded_descent_without_contact() -> None:
    arm, robot, rig = make_arm()
    with arm:
        hover(arm, rig, z=0.02)
        with pytest.raises(ContactNotFoundError):
            descend(arm, rig, max_travel=0.005)
        arm.wait(0.05)
        assert arm.pose().z == pytest.approx(0.015, abs=5e-4)
        assert robot.velocity[2] == pytest.approx(0.0, abs=1e-9)  # stopped after the failure


def test_protective_stop_during_descent() -> None:
    clock = FakeClock()
    robot = FakeUR5(clock=clock, pstop_below_z=0.05 - 0.0005)
    arm, robot, rig = make_arm(robot)
    with arm:
        hover(arm, rig)
        with pytest.raises(ProtectiveStopError, match="guarded descent"):
            descend(arm, rig)


def test_protective_stop_during_move() -> None:
    clock = FakeClock()
    robot = FakeUR5(clock=clock, pstop_below_z=0.10)
    arm, robot, _rig = make_arm(robot)
    with arm, pytest.raises(ProtectiveStopError, match="move"):
        arm.move_to(Pose(x=0.1, y=0.1, z=0.01), 0.2, 1.0)


def test_force_above_max_aborts() -> None:
    # A force that jumps past max_force_n between two samples (a hard object under the gel).
    clock = FakeClock()
    robot = FakeUR5(clock=clock, stiffness_n_per_m=500_000.0, pstop_force_n=1e9)
    arm, robot, rig = make_arm(robot)
    with arm:
        hover(arm, rig)
        with pytest.raises(ForceLimitError):
            descend(arm, rig)
        assert robot.commands[-1][0] == "speedStop"


def test_inverted_force_sign_is_reported() -> None:
    clock = FakeClock()
    robot = FakeUR5(clock=clock, force_sign=-1.0)
    arm, robot, rig = make_arm(robot)
    with arm:
        hover(arm, rig)
        with pytest.raises(HardwareError, match="force_sign"):
            descend(arm, rig)
    arm2, _, _ = make_arm(FakeUR5(clock=FakeClock(), force_sign=-1.0), force_sign=-1)
    with arm2:
        hover(arm2, rig)
        assert descend(arm2, rig).force_n == pytest.approx(20.0, abs=1.0)


# --- failures ---------------------------------------------------------------------------------


def test_command_returning_false_is_typed_error() -> None:
    arm, robot, _rig = make_arm()
    robot.fail_commands["moveL"] = 1
    with arm:
        with pytest.raises(UR5CommandError, match="moveL returned False"):
            arm.move_to(Pose(x=0.1, y=0.1, z=0.05), 0.2, 1.0)
        arm.move_to(Pose(x=0.1, y=0.1, z=0.05), 0.2, 1.0)  # the next one goes through


def test_command_refused_while_protective_stopped() -> None:
    arm, robot, _rig = make_arm()
    with arm:
        robot.protective_stopped = True
        with pytest.raises(ProtectiveStopError):
            arm.move_to(Pose(x=0.1, y=0.1, z=0.05), 0.2, 1.0)
        assert robot.commands == []  # nothing was sent to a stopped arm


def test_false_explained_by_protective_stop() -> None:
    arm, robot, rig = make_arm()
    with arm:
        hover(arm, rig)
        robot.fail_commands["zeroFtSensor"] = 1
        robot.protective_stopped = True
        robot.pstop_time = robot.clock.monotonic()
        # refused before sending, because the stop is checked first
        with pytest.raises(ProtectiveStopError):
            descend(arm, rig)


def test_reconnect_after_link_loss() -> None:
    arm, robot, _rig = make_arm()
    with arm:
        robot.drop_link()
        robot.reconnect_failures = 1  # the first attempt fails, the second succeeds
        arm.move_to(Pose(x=0.1, y=0.1, z=0.05), 0.2, 1.0)
        assert robot.link_up
        assert arm.pose().x == pytest.approx(0.1, abs=2e-4)


def test_link_lost_for_good_is_disconnected_error() -> None:
    arm, robot, _rig = make_arm(reconnect_attempts=2)
    with arm:
        robot.drop_link()
        robot.reconnect_failures = 10
        with pytest.raises(DeviceDisconnectedError, match="2 reconnect"):
            arm.pose()  # a stale pose is never returned


def test_link_lost_mid_descent() -> None:
    arm, robot, rig = make_arm()
    with arm:
        hover(arm, rig)
        original = robot.advance

        def drop_when_deep() -> None:
            original()
            if robot.link_up and robot.position[2] < 0.0505:
                robot.advance = original  # type: ignore[method-assign]
                robot.drop_link()

        robot.advance = drop_when_deep  # type: ignore[method-assign]
        with pytest.raises(UR5CommandError, match="link dropped"):
            descend(arm, rig)
        robot.advance = original  # type: ignore[method-assign]
        assert robot.link_up  # reconnected, ready for the next try


def test_ur_rtde_resends_a_velocity_after_its_own_reconnect_and_the_stamp_still_ends() -> None:
    """The library, not the driver, reconnects and resends a command whose send failed: the
    creep speedL arrives after the reconnect, and the descent loop still stops at the force."""
    arm, robot, rig = make_arm()
    with arm:
        hover(arm, rig)
        original = robot.command

        def drop_before_the_creep(name: str, *args: object) -> bool:
            speeds = [c for c in robot.commands if c[0] == "speedL"]
            if name == "speedL" and len(speeds) == 1 and robot.link_up:
                robot.drop_link()  # the send fails; ur_rtde reconnects and resends
            return original(name, *args)

        robot.command = drop_before_the_creep  # type: ignore[method-assign]
        reading = descend(arm, rig)
        assert [c[0] for c in robot.commands].count("reuploadScript") == 1
        assert [c[0] for c in robot.commands].count("speedL") == 2
        assert abs(reading.force_n - rig.stamp.force_n) <= rig.stamp.force_tolerance_n


# --- limits are enforced before anything is sent ----------------------------------------------


@pytest.mark.parametrize(
    ("case", "speed", "accel"),
    [
        ("x_above", 0.1, 1.0),
        ("y_below", 0.1, 1.0),
        ("z_below", 0.1, 1.0),
        ("z_above", 0.1, 1.0),
        ("nan", 0.1, 1.0),
        ("inside", 0.5, 1.0),  # above the travel speed 0.25
        ("inside", 0.0, 1.0),
        ("inside", 0.1, 9.0),  # above the acceleration limits
        ("inside", 1.5, 1.0),  # above the UR5's 1 m/s
    ],
)
def test_move_limits_refused_before_sending(case: str, speed: float, accel: float) -> None:
    arm, robot, rig = make_arm()
    ws = rig.workspace
    target = {
        "x_above": Pose(x=ws.x_max + 0.001, y=0.1, z=0.05),
        "y_below": Pose(x=0.1, y=ws.y_min - 0.001, z=0.05),
        "z_below": Pose(x=0.1, y=0.1, z=ws.z_min - 0.001),
        "z_above": Pose(x=0.1, y=0.1, z=ws.z_max + 0.001),
        "nan": Pose(x=float("nan"), y=0.1, z=0.05),
        "inside": Pose(x=0.1, y=0.1, z=0.05),
    }[case]
    with arm:
        before = list(robot.position)
        with pytest.raises(WorkspaceLimitError):
            arm.move_to(target, speed, accel)
        assert robot.commands == []
        assert robot.position == before


@pytest.mark.parametrize(
    ("force", "speed", "max_travel", "start_z"),
    [
        (20.0, 0.05, 0.006, 0.003),  # faster than descent_speed 0.02
        (80.0, 0.02, 0.006, 0.003),  # above max_force_n 60
        (20.0, 0.02, 0.02, 0.003),  # could go below z_min
        (20.0, 0.02, -0.001, 0.003),
    ],
)
def test_descent_limits_refused_before_sending(
    force: float, speed: float, max_travel: float, start_z: float
) -> None:
    arm, robot, rig = make_arm()
    with arm:
        hover(arm, rig, z=start_z)
        sent = len(robot.commands)
        with pytest.raises(WorkspaceLimitError):
            arm.descend_until_force(force, speed, rig.motion.descent_accel, max_travel)
        assert len(robot.commands) == sent


# --- recovery ---------------------------------------------------------------------------------


def test_recover_unlocks_protective_stop() -> None:
    clock = FakeClock()
    robot = FakeUR5(clock=clock, pstop_below_z=0.05 - 0.0005)
    arm, robot, rig = make_arm(robot)
    with arm:
        hover(arm, rig)
        with pytest.raises(ProtectiveStopError):
            descend(arm, rig)
        robot.pstop_below_z = None
        arm.recover()  # waits out the controller's 5 s refusal
        assert not robot.protective_stopped
        assert robot.program_running
        assert "closeSafetyPopup" in robot.dashboard_calls
        assert "unlockProtectiveStop" in robot.dashboard_calls
        assert robot.commands[-1][0] == "reuploadScript"
        hover(arm, rig)  # usable again


def test_recover_cannot_clear_emergency_stop() -> None:
    arm, robot, _ = make_arm()
    with arm:
        robot.emergency_stopped = True
        with pytest.raises(ProtectiveStopError, match="emergency"):
            arm.recover()


def test_now_ns_and_wait_use_the_clock() -> None:
    arm, _robot, _ = make_arm()
    t0 = arm.now_ns()
    arm.wait(0.5)
    assert arm.now_ns() - t0 == 500_000_000


# --- factory and real hardware ----------------------------------------------------------------


def test_factory_without_ur_rtde_says_how_to_install() -> None:
    rig = make_rig_config()
    assert isinstance(rig.arm, UR5Config)
    try:
        import rtde_control  # noqa: F401
    except ImportError:
        with pytest.raises(HardwareError, match=r"ssvtp\[ur5\]"):
            make_ur5_arm(rig.arm, RigContext(rig))
    else:
        assert isinstance(make_ur5_arm(rig.arm, RigContext(rig)), UR5Arm)


@pytest.mark.hardware
@pytest.mark.skipif(not os.environ.get("SSVTP_UR5_HOST"), reason="SSVTP_UR5_HOST not set")
def test_real_ur5_reads_pose() -> None:
    config = UR5Config(host=os.environ["SSVTP_UR5_HOST"])
    rig = RigConfig(arm=config)
    with make_ur5_arm(config, RigContext(rig)) as arm:
        p = arm.pose()
        assert all(math.isfinite(v) for v in (p.x, p.y, p.z, p.yaw))
        assert math.isfinite(arm.force())
