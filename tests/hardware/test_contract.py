"""The shared interface contract (tests/hardware/contract.py) over every backend.

Real drivers run on fakes of their vendor libraries; the sim backends come from
``make_rig(RigConfig())``. If ``hardware.sim.backends`` cannot be imported yet, the sim cases
skip with the reason.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from hardware.base import Arm, Camera, TactileSensor
from hardware.digit import DigitSensor
from hardware.registry import Rig, make_rig
from hardware.ur5 import UR5Arm
from hardware.webcam import Webcam
from schemas.hardware import DigitConfig, UR5Config, WebcamConfig
from schemas.rig import RigConfig
from tests.hardware import contract
from tests.hardware.fakes import FakeCaptureDevice, FakeClock, FakeRTDEBackend, FakeUR5, FakeV4L2

BACKENDS = ["real-on-fakes", "sim"]
ORIGIN = (0.3, -0.25, 0.05)


def _sim_rig() -> Rig:
    try:
        importlib.import_module("hardware.sim.backends")
    except ImportError as err:
        pytest.skip(f"hardware.sim.backends does not import yet: {err}")
    return make_rig(RigConfig())


# --- factories of fresh, unconnected devices ------------------------------------------------


def _ur5_factory() -> tuple[Callable[[], Arm], RigConfig]:
    rig = RigConfig(arm=UR5Config(host="ur5.fake", workspace_origin=ORIGIN))
    assert isinstance(rig.arm, UR5Config)
    arm_config = rig.arm

    def make() -> Arm:
        clock = FakeClock()
        robot = FakeUR5(clock=clock, surface_z=ORIGIN[2], noise_n=0.3)
        return UR5Arm(arm_config, rig, backend=FakeRTDEBackend(robot), clock=clock)

    return make, rig


def _webcam_factory() -> Callable[[], Camera]:
    def make() -> Camera:
        world = FakeV4L2()
        world.add("/dev/fake-video0", FakeCaptureDevice(width=640, height=480, prefill_age_s=0.2))
        config = WebcamConfig(
            device="/dev/fake-video0", width=640, height=480, focus=20, exposure=100
        )
        return Webcam(config, capture_factory=world.open)

    return make


def _digit_factory(root: Path) -> Callable[[], TactileSensor]:
    by_id = root / "by-id"
    by_id.mkdir(exist_ok=True)
    node = root / "video2"
    node.touch()
    link = by_id / "usb-Facebook_DIGIT_D20042-video-index0"
    if not link.exists():
        link.symlink_to(node)

    def make() -> TactileSensor:
        world = FakeV4L2()
        world.add(str(node), FakeCaptureDevice(fixed_size=True, prefill_age_s=0.2))
        config = DigitConfig(serial="D20042", by_id_dir=str(by_id))
        return DigitSensor(config, capture_factory=world.open)

    return make


@pytest.fixture(params=BACKENDS)
def arm_factory(request: pytest.FixtureRequest) -> Callable[[], Arm]:
    if request.param == "sim":
        _sim_rig()
        return lambda: _sim_rig().arm
    return _ur5_factory()[0]


@pytest.fixture(params=BACKENDS)
def camera_factory(request: pytest.FixtureRequest) -> Callable[[], Camera]:
    if request.param == "sim":
        _sim_rig()
        return lambda: _sim_rig().camera
    return _webcam_factory()


@pytest.fixture(params=BACKENDS)
def tactile_factory(request: pytest.FixtureRequest, tmp_path: Path) -> Callable[[], TactileSensor]:
    if request.param == "sim":
        _sim_rig()
        return lambda: _sim_rig().tactile
    return _digit_factory(tmp_path)


@pytest.fixture(params=BACKENDS)
def arm_under_test(request: pytest.FixtureRequest) -> Iterator[contract.ArmUnderTest]:
    if request.param == "sim":
        rig = _sim_rig()
        truth = rig.capabilities.ground_truth
        assert truth is not None
        with rig.arm:
            yield contract.ArmUnderTest(rig.arm, rig.config, truth.surface_height)
        return
    make, config = _ur5_factory()
    with make() as arm:
        yield contract.ArmUnderTest(arm, config, lambda x, y: config.workspace.table_z)


# --- the contract -----------------------------------------------------------------------------


def test_arm_lifecycle(arm_factory: Callable[[], Arm]) -> None:
    contract.check_lifecycle(arm_factory, lambda arm: arm.pose())


def test_camera_lifecycle(camera_factory: Callable[[], Camera]) -> None:
    contract.check_lifecycle(camera_factory, lambda camera: camera.read())


def test_tactile_lifecycle(tactile_factory: Callable[[], TactileSensor]) -> None:
    contract.check_lifecycle(tactile_factory, lambda sensor: sensor.read())


def test_arm_readings(arm_under_test: contract.ArmUnderTest) -> None:
    contract.check_arm_readings(arm_under_test)


def test_arm_moves(arm_under_test: contract.ArmUnderTest) -> None:
    contract.check_arm_moves(arm_under_test)


def test_arm_workspace_limits(arm_under_test: contract.ArmUnderTest) -> None:
    contract.check_arm_workspace_limits(arm_under_test)


def test_arm_guarded_descent(arm_under_test: contract.ArmUnderTest) -> None:
    contract.check_guarded_descent(arm_under_test)


def test_camera_reads(camera_factory: Callable[[], Camera]) -> None:
    with camera_factory() as camera:
        contract.check_camera_reads(camera)


def test_tactile_reads(tactile_factory: Callable[[], TactileSensor]) -> None:
    with tactile_factory() as sensor:
        contract.check_tactile_reads(sensor)
