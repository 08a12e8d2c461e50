"""Fakes of the vendor interfaces the real drivers talk to: ur_rtde and cv2.VideoCapture.

They imitate the behaviour the drivers must cope with, not just the signatures:

UR5 (:class:`FakeUR5` behind fake RTDEControl/RTDEReceive/DashboardClient objects)
  - a simulated TCP on a simulated clock (:class:`FakeClock`; the driver's sleeps advance it, so
    tests are instant and deterministic): asynchronous moveL at constant speed, speedL with an
    acceleration ramp, speedStop braking;
  - a flat surface whose force rises linearly with depth, plus a sensor offset that only
    zeroFtSensor removes and optional noise;
  - commands return False (never raise) when protective-stopped or when told to fail; a
    protective stop can be scheduled at a depth or a force; the dashboard refuses to unlock it
    within 5 s of the stop by raising RuntimeError, as ur_rtde 1.6.5's DashboardClient does for
    any reply but "Protective stop releasing";
  - a dropped link ends the control script and the arm stops; as ur_rtde's control interface,
    a command sent on a dropped link reconnects (re-uploading the control script) and resends
    itself, raising RuntimeError only when that reconnect fails; the receive side keeps
    serving stale values meanwhile;
  - reuploadScript() and reconnect() return once the script is sent: the program runs only
    SCRIPT_START_S later, so isProgramRunning() must be polled before the next command;
  - signatures (defaults, return types) are ur_rtde 1.6.5's; tests/hardware/test_contract.py
    checks them against the installed library.

V4L2 camera (:class:`FakeCaptureDevice` opened as :class:`FakeVideoCapture`)
  - frames produced in real time at a period, numbered; a ring of 4 driver buffers that, when
    full, drops new frames (so an undrained capture returns old ones, as OpenCV does);
  - grab() blocks until a frame is queued; properties that can be refused or read back wrong;
  - unplugging makes grab() fail and reopening fail until it is plugged back in.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
import numpy.typing as npt

Image = npt.NDArray[np.uint8]


# --- clock ------------------------------------------------------------------------------------


class FakeClock:
    """Simulated time: sleep() advances it at once."""

    EPOCH_NS = 1_700_000_000_000_000_000

    def __init__(self) -> None:
        self.t = 0.0

    def monotonic(self) -> float:
        return self.t

    def sleep(self, seconds: float) -> None:
        self.t += max(0.0, seconds)

    def time_ns(self) -> int:
        return self.EPOCH_NS + int(self.t * 1e9)


# --- UR5 --------------------------------------------------------------------------------------

SCRIPT_START_S = 0.2  # from a script upload to the program running on the controller
UNLOCK_REFUSED = (
    "Unlock protective stop failure: Cannot unlock protective stop until 5s after occurrence. "
    "Always inspect cause of protective stop before unlocking"
)


@dataclass
class FakeUR5:
    """The robot behind the three fake interfaces (base frame, metres)."""

    clock: FakeClock
    position: list[float] = field(default_factory=lambda: [0.35, -0.15, 0.15])
    rotvec: list[float] = field(default_factory=lambda: [math.pi, 0.0, 0.0])
    surface_z: float = 0.05  # base-frame height of the surface the tool presses
    stiffness_n_per_m: float = 10_000.0  # 10 N/mm: gel plus cloth
    sensor_offset_n: float = 4.0  # what zeroFtSensor removes
    noise_n: float = 0.0
    force_sign: float = 1.0  # +Fz when the surface pushes the tool up
    pstop_below_z: float | None = None
    pstop_force_n: float = 150.0
    fail_commands: dict[str, int] = field(default_factory=dict)
    reconnect_failures: int = 0
    report_negated_rotvec: bool = True  # the controller may report -u*pi for a half turn
    # state
    link_up: bool = True  # the receive interface's connection
    control_up: bool = True  # the control interface's own connection (drops with the link)
    program_running: bool = True
    program_starts_at: float | None = None  # a script was uploaded; it runs from then on
    protective_stopped: bool = False
    emergency_stopped: bool = False
    pstop_time: float = -1e9
    velocity: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    target_velocity: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    accel: float = 0.0
    move_target: list[float] | None = None
    move_speed: float = 0.0
    pending_rotvec: list[float] | None = None
    zero_n: float = 0.0
    last_t: float = 0.0
    commands: list[tuple[str, tuple[object, ...]]] = field(default_factory=list)
    dashboard_calls: list[str] = field(default_factory=list)
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))
    stale_pose: list[float] | None = None
    stale_force: list[float] | None = None

    # -- physics -------------------------------------------------------------------------------

    def advance(self) -> None:
        now = self.clock.monotonic()
        dt = now - self.last_t
        self.last_t = now
        if dt <= 0 or self.protective_stopped or self.emergency_stopped:
            return
        steps = max(1, math.ceil(dt / 0.0005))  # integrate in 0.5 ms steps
        h = dt / steps
        for _ in range(steps):
            self._step(h)
            if self.protective_stopped:
                return

    def _step(self, h: float) -> None:
        if self.move_target is not None:
            delta = [t - p for t, p in zip(self.move_target, self.position, strict=True)]
            dist = math.sqrt(sum(d * d for d in delta))
            step = self.move_speed * h
            if dist <= step:
                self.position = list(self.move_target)
                self.move_target = None
                if self.pending_rotvec is not None:
                    self.rotvec, self.pending_rotvec = self.pending_rotvec, None
            else:
                self.position = [
                    p + d / dist * step for p, d in zip(self.position, delta, strict=True)
                ]
        else:
            for i in range(3):
                dv = self.target_velocity[i] - self.velocity[i]
                max_dv = self.accel * h
                self.velocity[i] += max(-max_dv, min(max_dv, dv))
                self.position[i] += self.velocity[i] * h
        if (
            self.pstop_below_z is not None and self.position[2] < self.pstop_below_z
        ) or self.true_force() > self.pstop_force_n:
            self._protective_stop()

    def _protective_stop(self) -> None:
        self.protective_stopped = True
        self.program_running, self.program_starts_at = False, None
        self.pstop_time = self.clock.monotonic()
        self.velocity = [0.0, 0.0, 0.0]
        self.target_velocity = [0.0, 0.0, 0.0]
        self.move_target = None

    def true_force(self) -> float:
        return self.stiffness_n_per_m * max(0.0, self.surface_z - self.position[2])

    def measured_fz(self) -> float:
        noise = float(self.rng.normal(0.0, self.noise_n)) if self.noise_n else 0.0
        return self.force_sign * (self.true_force() + self.sensor_offset_n - self.zero_n + noise)

    # -- command plumbing ----------------------------------------------------------------------

    def command(self, name: str, *args: object) -> bool:
        """Record a control command; False when the controller would refuse it. On a dropped
        link, reconnect and resend first, as ur_rtde does; raise only if that fails."""
        if not self.control_up:
            if not self.reconnect():
                raise RuntimeError("RTDEControlInterface: Could not reconnect to robot...")
            self.control_up = True
            self.upload_script()
            while self.program_starts_at is not None:  # the library waits for its script
                self.clock.sleep(0.002)
                self.script_running()
        self.advance()
        self.commands.append((name, args))
        if self.fail_commands.get(name, 0) > 0:
            self.fail_commands[name] -= 1
            return False
        return not (self.protective_stopped or self.emergency_stopped or not self.script_running())

    def upload_script(self) -> bool:
        """A script upload: False when stopped; otherwise the program runs SCRIPT_START_S on."""
        self.commands.append(("reuploadScript", ()))
        if self.protective_stopped or self.emergency_stopped:
            return False
        self.program_running = False
        self.program_starts_at = self.clock.monotonic() + SCRIPT_START_S
        return True

    def script_running(self) -> bool:
        if self.program_starts_at is not None and self.clock.monotonic() >= self.program_starts_at:
            self.program_running, self.program_starts_at = True, None
        return self.program_running

    def reconnect(self) -> bool:
        if self.reconnect_failures > 0:
            self.reconnect_failures -= 1
            return False
        self.link_up = True
        return True

    def drop_link(self) -> None:
        """The network goes: the control script ends with it, and the arm stops."""
        self.advance()
        self.stale_pose = self.tcp_pose()
        self.stale_force = self.tcp_force()
        self.link_up = self.control_up = False
        self.program_running, self.program_starts_at = False, None
        self.velocity = [0.0, 0.0, 0.0]
        self.target_velocity = [0.0, 0.0, 0.0]
        self.move_target = None

    def tcp_pose(self) -> list[float]:
        rv = self.rotvec
        if self.report_negated_rotvec and abs(math.sqrt(sum(r * r for r in rv)) - math.pi) < 1e-9:
            rv = [-r for r in rv]
        return [*self.position, *rv]

    def tcp_force(self) -> list[float]:
        return [0.0, 0.0, self.measured_fz(), 0.0, 0.0, 0.0]


class FakeRTDEControl:
    def __init__(self, robot: FakeUR5) -> None:
        self.robot = robot

    def moveL(  # noqa: N802
        self,
        pose: Sequence[float],
        speed: float = 0.25,
        acceleration: float = 1.2,
        asynchronous: bool = False,
    ) -> bool:
        r = self.robot
        if not r.command("moveL", list(pose), speed, acceleration, asynchronous):
            return False
        r.move_target = [float(v) for v in pose[:3]]
        r.move_speed = speed
        r.pending_rotvec = [float(v) for v in pose[3:6]]
        r.velocity = [0.0, 0.0, 0.0]
        r.target_velocity = [0.0, 0.0, 0.0]
        if not asynchronous:
            while r.move_target is not None and not r.protective_stopped:
                r.clock.sleep(0.002)
                r.advance()
            return not r.protective_stopped
        return True

    def speedL(  # noqa: N802
        self, xd: Sequence[float], acceleration: float = 0.25, time: float = 0.0
    ) -> bool:
        r = self.robot
        if not r.command("speedL", list(xd), acceleration, time):
            return False
        r.move_target = None
        r.target_velocity = [float(v) for v in xd[:3]]
        r.accel = acceleration
        return True

    def speedStop(self, a: float = 10.0) -> bool:  # noqa: N802
        r = self.robot
        accepted = r.command("speedStop", a)
        r.target_velocity = [0.0, 0.0, 0.0]
        r.accel = a
        return accepted

    def stopL(self, a: float = 10.0, asynchronous: bool = False) -> None:  # noqa: N802
        r = self.robot
        r.command("stopL", a, asynchronous)
        r.move_target = None
        r.target_velocity = [0.0, 0.0, 0.0]
        r.accel = a

    def zeroFtSensor(self) -> bool:  # noqa: N802
        r = self.robot
        if not r.command("zeroFtSensor"):
            return False
        r.zero_n = r.true_force() + r.sensor_offset_n
        return True

    def isConnected(self) -> bool:  # noqa: N802
        return self.robot.control_up

    def reconnect(self) -> bool:
        """As ur_rtde: reconnect and re-upload the control script (running a little later)."""
        r = self.robot
        if not r.reconnect():
            return False
        r.control_up = True
        r.upload_script()
        return True

    def isProgramRunning(self) -> bool:  # noqa: N802
        return self.robot.script_running() and self.robot.control_up

    def reuploadScript(self) -> bool:  # noqa: N802
        return self.robot.upload_script()

    def stopScript(self) -> None:  # noqa: N802
        self.robot.commands.append(("stopScript", ()))

    def disconnect(self) -> None:
        pass


class FakeRTDEReceive:
    def __init__(self, robot: FakeUR5) -> None:
        self.robot = robot
        self.reads = 0

    def _fresh(self) -> bool:
        self.reads += 1
        if self.robot.link_up:
            self.robot.advance()
            return True
        return False

    def getActualTCPPose(self) -> list[float]:  # noqa: N802
        r = self.robot
        return r.tcp_pose() if self._fresh() or r.stale_pose is None else list(r.stale_pose)

    def getActualTCPForce(self) -> list[float]:  # noqa: N802
        r = self.robot
        return r.tcp_force() if self._fresh() or r.stale_force is None else list(r.stale_force)

    def isProtectiveStopped(self) -> bool:  # noqa: N802
        self._fresh()
        return self.robot.protective_stopped

    def isEmergencyStopped(self) -> bool:  # noqa: N802
        self._fresh()
        return self.robot.emergency_stopped

    def isConnected(self) -> bool:  # noqa: N802
        return self.robot.link_up

    def reconnect(self) -> bool:
        return self.robot.reconnect()

    def disconnect(self) -> None:
        pass


class FakeDashboard:
    def __init__(self, robot: FakeUR5) -> None:
        self.robot = robot
        self.connected = False

    def connect(self, timeout_ms: int = 2000) -> None:
        self.connected = True

    def isConnected(self) -> bool:  # noqa: N802
        return self.connected

    def unlockProtectiveStop(self) -> None:  # noqa: N802
        r = self.robot
        r.dashboard_calls.append("unlockProtectiveStop")
        if r.protective_stopped and r.clock.monotonic() - r.pstop_time < 5.0:
            raise RuntimeError(UNLOCK_REFUSED)
        r.protective_stopped = False

    def closeSafetyPopup(self) -> None:  # noqa: N802
        self.robot.dashboard_calls.append("closeSafetyPopup")

    def disconnect(self) -> None:
        self.connected = False


class FakeRTDEBackend:
    """Builds fake vendor interfaces; ``unreachable`` imitates nothing listening at the host."""

    def __init__(self, robot: FakeUR5) -> None:
        self.robot = robot
        self.unreachable = False
        self.receive_interface: FakeRTDEReceive | None = None

    def receive(self, host: str, frequency_hz: float) -> FakeRTDEReceive:
        if self.unreachable:
            raise RuntimeError(f"Failed to connect to {host}")
        self.receive_interface = FakeRTDEReceive(self.robot)
        return self.receive_interface

    def control(self, host: str, frequency_hz: float) -> FakeRTDEControl:
        if self.unreachable:
            raise RuntimeError(f"Failed to connect to {host}")
        return FakeRTDEControl(self.robot)

    def dashboard(self, host: str) -> FakeDashboard:
        return FakeDashboard(self.robot)


# --- V4L2 -------------------------------------------------------------------------------------


def numbered_frame(index: int, height: int, width: int) -> Image:
    """A uniform grey frame whose value encodes its number (mod 256)."""
    return np.full((height, width, 3), index % 256, dtype=np.uint8)


def frame_index(value: int, device: FakeCaptureDevice) -> int:
    """The newest produced frame number that a :func:`numbered_frame` value can stand for."""
    return max(i for i in device.produced_wall_ns if i % 256 == value)


@dataclass
class FakeCaptureDevice:
    """A V4L2 capture device producing numbered frames in real time."""

    width: int = 320
    height: int = 240
    period_s: float = 0.004
    buffers: int = 4  # OpenCV's V4L2 default ring
    frame_factory: Callable[[int, int, int], Image] = numbered_frame
    fixed_size: bool = False  # the DIGIT always streams its native size
    driver_timestamps: bool = False  # report CAP_PROP_POS_MSEC as CLOCK_MONOTONIC ms
    refuse: set[int] = field(default_factory=set)
    readback: dict[int, float] = field(default_factory=dict)
    plugged: bool = True
    stalled: bool = False  # streaming but no frames arrive (a hung sensor)
    prefill_age_s: float = 0.0  # the stream started this long before open: a full, stale ring
    opens: int = 0
    set_calls: list[tuple[int, float]] = field(default_factory=list)
    produced_wall_ns: dict[int, int] = field(default_factory=dict)

    def production_wall_ns(self, index: int) -> int:
        return self.produced_wall_ns[index]


class FakeVideoCapture:
    """``cv2.VideoCapture`` over a :class:`FakeCaptureDevice`."""

    def __init__(self, device: FakeCaptureDevice | None) -> None:
        self.device = device
        self.opened = device is not None and device.plugged
        self.props: dict[int, float] = {}
        self.released = False
        if device is not None and self.opened:
            device.opens += 1
            self.props = {
                cv2.CAP_PROP_FRAME_WIDTH: float(device.width),
                cv2.CAP_PROP_FRAME_HEIGHT: float(device.height),
                cv2.CAP_PROP_FPS: 1.0 / device.period_s,
            }
        self._start = time.monotonic() - (device.prefill_age_s if device is not None else 0.0)
        self._mono_offset_ns = time.time_ns() - time.monotonic_ns()
        self._considered = -1  # the last frame index handed to the ring (or dropped)
        self._ring: deque[int] = deque()
        self._current: int | None = None
        self._lock = threading.Lock()

    # ring model: productions since the last call fill free buffers in order, the rest drop
    def _produce_until(self, now: float) -> None:
        dev = self.device
        assert dev is not None
        latest = math.floor((now - self._start) / dev.period_s)
        for index in range(self._considered + 1, latest + 1):
            mono = self._start + index * dev.period_s
            dev.produced_wall_ns[index] = int(mono * 1e9) + self._mono_offset_ns
            if len(self._ring) < dev.buffers:
                self._ring.append(index)
        self._considered = max(self._considered, latest)

    def isOpened(self) -> bool:  # noqa: N802
        return self.opened

    def grab(self) -> bool:
        dev = self.device
        if not self.opened or dev is None or not dev.plugged:
            return False
        while True:
            if dev.stalled:
                stalled_since = time.monotonic()
                while dev.stalled:  # V4L2's select() would give up after its timeout
                    time.sleep(0.002)
                    if self.released or time.monotonic() - stalled_since > 2.0:
                        return False
            with self._lock:
                now = time.monotonic()
                self._produce_until(now)
                if self._ring:
                    self._current = self._ring.popleft()
                    return True
                next_at = self._start + (self._considered + 1) * dev.period_s
            time.sleep(max(0.0, next_at - time.monotonic()) + 1e-5)
            if not dev.plugged or self.released:
                return False

    def retrieve(self) -> tuple[bool, Image | None]:
        dev = self.device
        if dev is None or not dev.plugged or self._current is None:
            return False, None
        if dev.fixed_size:
            h, w = dev.height, dev.width
        else:
            h = int(self.props.get(cv2.CAP_PROP_FRAME_HEIGHT, dev.height))
            w = int(self.props.get(cv2.CAP_PROP_FRAME_WIDTH, dev.width))
        return True, dev.frame_factory(self._current, h, w)

    def read(self) -> tuple[bool, Image | None]:
        return self.retrieve() if self.grab() else (False, None)

    def set(self, prop_id: int, value: float) -> bool:
        dev = self.device
        if dev is None or not self.opened:
            return False
        dev.set_calls.append((prop_id, value))
        if prop_id in dev.refuse:
            return False
        self.props[prop_id] = float(value)
        return True

    def get(self, prop_id: int) -> float:
        dev = self.device
        if dev is None:
            return 0.0
        if prop_id == cv2.CAP_PROP_POS_MSEC:
            if not dev.driver_timestamps or self._current is None:
                return 0.0
            return (self._start + self._current * dev.period_s) * 1000.0
        if prop_id in dev.readback:
            return dev.readback[prop_id]
        return self.props.get(prop_id, -1.0)

    def release(self) -> None:
        self.released = True
        self.opened = False


class FakeV4L2:
    """Device nodes by path; :meth:`open` is the ``cv2.VideoCapture`` stand-in."""

    def __init__(self) -> None:
        self.devices: dict[str, FakeCaptureDevice] = {}
        self.captures: list[FakeVideoCapture] = []
        self.api_preferences: list[int] = []

    def add(self, path: str, device: FakeCaptureDevice) -> FakeCaptureDevice:
        self.devices[path] = device
        return device

    def open(self, path: str, api_preference: int) -> FakeVideoCapture:
        self.api_preferences.append(api_preference)
        cap = FakeVideoCapture(self.devices.get(path))
        self.captures.append(cap)
        return cap
