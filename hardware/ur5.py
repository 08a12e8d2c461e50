"""UR5 arm through ur_rtde (the optional extra ``ur5``).

The vendor modules (``rtde_control``, ``rtde_receive``, ``dashboard_client``) are imported only
when a UR5 is actually used, so this module imports everywhere; tests pass a fake
:class:`RTDEBackend` instead.

Facts of ur_rtde this driver is built around:

- commands return ``False`` (they do not raise) when the robot is stopped, the control script is
  not running or a call timed out, so every result is checked, and a ``False`` is explained by
  reading the safety state (:class:`~hardware.errors.ProtectiveStopError`) or the link;
- the receive interface keeps serving the *last* values after the link drops, so connectivity is
  checked before any reading is trusted;
- motions are sent asynchronously and polled at the RTDE rate, so a protective stop during a move
  is seen while it happens, not only when a blocking call returns;
- a CB3 estimates the TCP force from joint currents: noisy and offset, hence ``zeroFtSensor``
  off contact, an exponential filter and a hard upper bound on the raw value;
- the control interface reconnects and resends a command by itself when its send fails (it
  raises only if that reconnect fails), so any command, a velocity included, may reach the
  robot after a link drop: nothing here relies on a command *not* being resent. What bounds a
  resent ``speedL`` is the descent loop itself, which polls force, safety and the link every
  control period and stops at the force threshold (or raises);
- ``reuploadScript()`` and ``reconnect()`` return once the control script is sent, before it
  runs: :meth:`UR5Arm._await_script` polls ``isProgramRunning()`` before the next command;
- ``DashboardClient.unlockProtectiveStop()`` raises ``RuntimeError`` for any reply but
  "Protective stop releasing", which the controller refuses for 5 s after a stop: it is retried
  until a deadline.

Frames: the workspace frame's axes are parallel to the robot base frame and its origin sits at
``UR5Config.workspace_origin`` there. A straight-down tool with yaw ``psi`` has the orientation
``Rz(psi) @ Rx(pi)``, whose rotation vector is ``pi * (cos(psi/2), sin(psi/2), 0)``.
"""

from __future__ import annotations

import importlib.util
import logging
import math
import time
from collections.abc import Callable, Sequence
from typing import Protocol

import numpy as np
import numpy.typing as npt

from hardware.base import Arm, ContactReading
from hardware.errors import (
    ContactNotFoundError,
    DeviceDisconnectedError,
    HardwareError,
    ProtectiveStopError,
    WorkspaceLimitError,
)
from hardware.registry import RigContext
from schemas.geometry import Pose
from schemas.hardware import UR5Config
from schemas.rig import RigConfig

logger = logging.getLogger(__name__)

Vector6 = list[float]

# UR5 datasheet: tool speed up to 1 m/s. ur_rtde itself range-checks moveL accelerations up to
# 150 m/s^2; the rig's MotionLimits are far tighter and are what normally binds.
UR5_MAX_TOOL_SPEED = 1.0
UR5_MAX_TOOL_ACCEL = 150.0
# Deceleration of the stop at the force threshold: abrupt, so the overshoot is set by the control
# period, not by braking (at 5 mm/s it stops within 3 micrometres); well inside the UR's limits.
STOP_DECEL = 5.0
# Guarded descent: fast until the raw force shows contact, then approach the target so the
# filter's lag and the loop's delay cost little force overshoot: each period the speed is the
# one that closes APPROACH_GAIN of the remaining force error in one period (from the
# stiffness measured on the way in), at most CREEP_STEP_N of force rise per period and a
# quarter of the descent speed. A gain well below 1 / (delay in periods) keeps the delayed
# loop from overshooting: with the CB3's ~3 periods of delay, 0.2 (measured on the sim and the
# fake: within the stamp tolerance at stiffnesses of 4-100 N/mm).
CREEP_START_FRACTION = 0.4
CREEP_SPEED_FRACTION = 0.25  # at most a quarter of the descent speed
CREEP_STEP_N = 0.4  # the most force rise per control period while approaching
APPROACH_GAIN = 0.3  # share of the remaining force error closed per period
MIN_CREEP_SPEED = 0.0005  # m/s: never slower, so a very stiff spot still ends in time
SETTLE_PERIODS = 8  # samples averaged for the reported contact force after stopping
SLOPE_WINDOW = 4  # periods over which the filtered force's rise is measured
# Arrival of a linear move: within these of the target and no longer moving.
ARRIVAL_POS_TOL = 0.0002
ARRIVAL_YAW_TOL = 0.002
STEADY_STEP = 0.00001
# The controller refuses to unlock a protective stop for 5 s after it happened.
UNLOCK_WINDOW_S = 8.0
UNLOCK_RETRY_S = 0.5
SCRIPT_START_TIMEOUT_S = 5.0  # from a script upload to the program running
RECONNECT_BACKOFF_S = 0.5


def measured_stiffness(touch: Sequence[tuple[float, float]]) -> float:
    """N/m from the fast approach's (z, raw force) samples: the force now against the last
    sample with at most half of it (a difference of several newtons, well above CB3 noise);
    0 when there is no such sample."""
    z_now, f_now = touch[-1]
    for z, f in reversed(touch[:-1]):
        if f <= 0.5 * f_now and z - z_now > 1e-6:
            return (f_now - f) / (z - z_now)
    return 0.0


def approach_speed(stiffness: float, error_n: float, speed: float, period_s: float) -> float:
    """Descent speed once in contact (m/s): close APPROACH_GAIN of the remaining force error
    per period, at most CREEP_STEP_N of rise per period and CREEP_SPEED_FRACTION of the
    descent speed, never below MIN_CREEP_SPEED. The sim's latency model runs the same law."""
    fastest = speed * CREEP_SPEED_FRACTION
    if stiffness <= 0.0:
        return fastest
    rise = min(CREEP_STEP_N, APPROACH_GAIN * max(0.0, error_n))
    return max(MIN_CREEP_SPEED, min(fastest, rise / (stiffness * period_s)))


class UR5CommandError(HardwareError):
    """ur_rtde refused a command (returned False) while the robot was neither stopped nor
    disconnected: the control script is not running, remote control is off, or it timed out."""


class ForceLimitError(HardwareError):
    """The measured force exceeded ``UR5Config.max_force_n``; the arm was stopped."""


# --- the vendor interface, as far as this driver uses it ------------------------------------


class RTDEControl(Protocol):
    def moveL(  # noqa: N802 - ur_rtde's spelling
        self,
        pose: Sequence[float],
        speed: float = 0.25,
        acceleration: float = 1.2,
        asynchronous: bool = False,
    ) -> bool: ...

    def speedL(  # noqa: N802
        self, xd: Sequence[float], acceleration: float = 0.25, time: float = 0.0
    ) -> bool: ...

    def speedStop(self, a: float = 10.0) -> bool: ...  # noqa: N802

    def stopL(self, a: float = 10.0, asynchronous: bool = False) -> None: ...  # noqa: N802

    def zeroFtSensor(self) -> bool: ...  # noqa: N802

    def isConnected(self) -> bool: ...  # noqa: N802

    def reconnect(self) -> bool: ...

    def isProgramRunning(self) -> bool: ...  # noqa: N802

    def reuploadScript(self) -> bool: ...  # noqa: N802

    def stopScript(self) -> None: ...  # noqa: N802

    def disconnect(self) -> None: ...


class RTDEReceive(Protocol):
    def getActualTCPPose(self) -> Sequence[float]: ...  # noqa: N802

    def getActualTCPForce(self) -> Sequence[float]: ...  # noqa: N802

    def isProtectiveStopped(self) -> bool: ...  # noqa: N802

    def isEmergencyStopped(self) -> bool: ...  # noqa: N802

    def isConnected(self) -> bool: ...  # noqa: N802

    def reconnect(self) -> bool: ...

    def disconnect(self) -> None: ...


class Dashboard(Protocol):
    def connect(self, timeout_ms: int = 2000) -> None: ...

    def isConnected(self) -> bool: ...  # noqa: N802

    def unlockProtectiveStop(self) -> None: ...  # noqa: N802 - raises RuntimeError if refused

    def closeSafetyPopup(self) -> None: ...  # noqa: N802

    def disconnect(self) -> None: ...


class RTDEBackend(Protocol):
    """Constructs the three vendor interfaces; :class:`URRTDEBackend` in production."""

    def receive(self, host: str, frequency_hz: float) -> RTDEReceive: ...

    def control(self, host: str, frequency_hz: float) -> RTDEControl: ...

    def dashboard(self, host: str) -> Dashboard: ...


class URRTDEBackend:
    """The real ur_rtde, imported on first use."""

    def receive(self, host: str, frequency_hz: float) -> RTDEReceive:
        import rtde_receive

        interface: RTDEReceive = rtde_receive.RTDEReceiveInterface(host, frequency_hz)
        return interface

    def control(self, host: str, frequency_hz: float) -> RTDEControl:
        import rtde_control

        interface: RTDEControl = rtde_control.RTDEControlInterface(host, frequency_hz)
        return interface

    def dashboard(self, host: str) -> Dashboard:
        import dashboard_client

        client: Dashboard = dashboard_client.DashboardClient(host)
        return client


class Clock(Protocol):
    """Time as the driver sees it; the system clock on a rig, a simulated one in tests."""

    def monotonic(self) -> float: ...

    def sleep(self, seconds: float) -> None: ...

    def time_ns(self) -> int: ...


class SystemClock:
    def monotonic(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        time.sleep(seconds)

    def time_ns(self) -> int:
        return time.time_ns()


# --- frames -----------------------------------------------------------------------------------


def workspace_to_base(pose: Pose, origin: Sequence[float]) -> Vector6:
    """Workspace-frame straight-down pose -> UR TCP pose ``[x, y, z, rx, ry, rz]`` (base frame).

    ``Rz(yaw) @ Rx(pi)`` is a half turn about the horizontal axis at angle ``yaw / 2``.
    """
    half = pose.yaw / 2.0
    return [
        pose.x + origin[0],
        pose.y + origin[1],
        pose.z + origin[2],
        math.pi * math.cos(half),
        math.pi * math.sin(half),
        0.0,
    ]


def rotvec_to_matrix(rotvec: Sequence[float]) -> npt.NDArray[np.float64]:
    """Rodrigues' formula."""
    r = np.asarray(rotvec, dtype=np.float64)
    theta = float(np.linalg.norm(r))
    if theta < 1e-12:
        return np.eye(3)
    k = r / theta
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    result: npt.NDArray[np.float64] = (
        np.eye(3) + math.sin(theta) * kx + (1.0 - math.cos(theta)) * (kx @ kx)
    )
    return result


def base_to_workspace(tcp: Sequence[float], origin: Sequence[float]) -> Pose:
    """UR TCP pose (base frame, rotation vector) -> workspace-frame pose.

    The yaw is the heading of the tool's x axis, so any of the equivalent rotation vectors the
    controller may report (``u * pi`` or ``-u * pi``) gives the same pose.
    """
    rot = rotvec_to_matrix(tcp[3:6])
    return Pose(
        x=float(tcp[0]) - origin[0],
        y=float(tcp[1]) - origin[1],
        z=float(tcp[2]) - origin[2],
        yaw=math.atan2(float(rot[1, 0]), float(rot[0, 0])),
    )


def tool_tilt(tcp: Sequence[float]) -> float:
    """Angle (rad) between the tool's z axis and straight down."""
    rot = rotvec_to_matrix(tcp[3:6])
    return math.acos(max(-1.0, min(1.0, -float(rot[2, 2]))))


def _wrap(angle: float) -> float:
    return math.atan2(math.sin(angle), math.cos(angle))


# --- the driver -------------------------------------------------------------------------------


class _LinkLostError(Exception):
    """Internal: the RTDE link dropped during a loop."""


class UR5Arm(Arm):
    """A UR5 whose TCP (set on the pendant) is the tactile sensor's contact centre."""

    def __init__(
        self,
        config: UR5Config,
        rig: RigConfig,
        *,
        backend: RTDEBackend | None = None,
        clock: Clock | None = None,
    ) -> None:
        super().__init__()
        self._config = config
        self._rig = rig
        self._backend: RTDEBackend = backend or URRTDEBackend()
        self._clock: Clock = clock or SystemClock()
        self._origin = config.workspace_origin
        self._period = 1.0 / config.frequency_hz
        self._rx: RTDEReceive | None = None
        self._ctl: RTDEControl | None = None
        self._dash: Dashboard | None = None
        self._in_motion = False

    # --- lifecycle ----------------------------------------------------------------------------

    def _connect(self) -> None:
        host, freq = self._config.host, self._config.frequency_hz
        try:
            self._rx = self._backend.receive(host, freq)
        except RuntimeError as err:  # ur_rtde raises at once when nothing listens
            raise DeviceDisconnectedError(f"UR5: cannot reach RTDE at {host}: {err}") from err
        try:
            self._ctl = self._backend.control(host, freq)
        except RuntimeError as err:
            _quietly(self._rx.disconnect)
            self._rx = None
            raise DeviceDisconnectedError(
                f"UR5: cannot start the RTDE control script at {host} (robot powered, brakes "
                f"released, remote control on?): {err}"
            ) from err

    def _disconnect(self) -> None:
        if self._ctl is not None:
            _quietly(self._ctl.stopScript)
            _quietly(self._ctl.disconnect)
        if self._rx is not None:
            _quietly(self._rx.disconnect)
        if self._dash is not None:
            _quietly(self._dash.disconnect)
        self._ctl = self._rx = self._dash = None

    @property
    def _receive(self) -> RTDEReceive:
        if self._rx is None:
            self._require_connected()
            raise DeviceDisconnectedError("UR5: receive interface missing")
        return self._rx

    @property
    def _control(self) -> RTDEControl:
        if self._ctl is None:
            self._require_connected()
            raise DeviceDisconnectedError("UR5: control interface missing")
        return self._ctl

    # --- clock --------------------------------------------------------------------------------

    def now_ns(self) -> int:
        return self._clock.time_ns()

    def wait(self, seconds: float) -> None:
        self._clock.sleep(seconds)

    # --- readings -----------------------------------------------------------------------------

    def pose(self) -> Pose:
        self._require_connected()
        return base_to_workspace(self._tcp(), self._origin)

    def force(self) -> float:
        self._require_connected()
        return self._raw_force()

    def _tcp(self) -> list[float]:
        return [float(v) for v in self._read(self._receive.getActualTCPPose)]

    def _raw_force(self) -> float:
        wrench = self._read(self._receive.getActualTCPForce)
        return self._config.force_sign * float(wrench[2])

    def _read(self, getter: Callable[[], Sequence[float]]) -> Sequence[float]:
        """A receive-side value, from a live link only (a dead one serves stale values).

        Between motions a lost link is reconnected here. During one it is not: the control
        script dies with the link, so the motion is over and the loop must know it.
        """
        if self._in_motion:
            if not self._link_ok():
                raise _LinkLostError
            try:
                return getter()
            except RuntimeError:
                raise _LinkLostError from None
        self._ensure_link()
        try:
            return getter()
        except RuntimeError:
            self._reconnect()
            return getter()

    # --- links and safety ---------------------------------------------------------------------

    def _link_ok(self) -> bool:
        try:
            return bool(self._receive.isConnected() and self._control.isConnected())
        except RuntimeError:
            return False

    def _ensure_link(self) -> None:
        if not self._link_ok():
            self._reconnect()

    def _reconnect(self) -> None:
        attempts = self._config.reconnect_attempts
        last: Exception | None = None
        for attempt in range(1, attempts + 1):
            logger.warning("UR5: RTDE link lost; reconnecting (%d/%d)", attempt, attempts)
            try:
                rx_ok = self._receive.isConnected() or self._receive.reconnect()
                ctl_ok = self._control.isConnected() or self._control.reconnect()
                if rx_ok and ctl_ok:
                    logger.info("UR5: RTDE link back after %d attempt(s)", attempt)
                    if self._stop_reason() is None:  # a stopped robot runs no script
                        self._await_script("the reconnect")
                    return
            except RuntimeError as err:
                last = err
            self._clock.sleep(RECONNECT_BACKOFF_S * attempt)
        raise DeviceDisconnectedError(
            f"UR5: RTDE link to {self._config.host} lost and {attempts} reconnect attempt(s) "
            f"failed{': ' + str(last) if last else ''}"
        )

    def _stop_reason(self) -> str | None:
        """Why the safety system holds the arm, or None. Needs a live link."""
        if self._receive.isEmergencyStopped():
            return "emergency stop engaged (release the e-stop, then reset on the pendant)"
        if self._receive.isProtectiveStopped():
            return "protective stop (remove the cause, then recover())"
        return None

    def _check_safety(self, what: str) -> None:
        """Raise if the link is down (:class:`_LinkLostError`) or the arm is safety-stopped."""
        if not self._link_ok():
            raise _LinkLostError
        reason = self._stop_reason()
        if reason is not None:
            raise ProtectiveStopError(f"UR5 stopped during {what}: {reason}")

    def _ensure_ready(self, what: str) -> None:
        """Before sending anything: a live link and no safety stop."""
        self._ensure_link()
        reason = self._stop_reason()
        if reason is not None:
            raise ProtectiveStopError(f"UR5 cannot {what}: {reason}")

    def _command(self, what: str, call: Callable[[], object], *, retry: bool) -> None:
        """Send one command and turn a False result into the typed error that explains it.

        ur_rtde has already reconnected and resent the command itself when it raises here (it
        raises only if its own reconnect failed). ``retry``: the command is idempotent (an
        absolute move), so the driver resends it once more after its own reconnect; other
        commands it does not resend itself (ur_rtde may have, see the module docstring).
        """
        for attempt in range(2):
            error: RuntimeError | None = None
            try:
                result = call()
            except RuntimeError as err:  # some ur_rtde versions raise when the script is gone
                result, error = False, err
            if result is not False:
                return
            if self._link_ok():
                reason = self._stop_reason()
                if reason is not None:
                    raise ProtectiveStopError(f"UR5 {what} refused: {reason}")
                raise UR5CommandError(
                    f"UR5 {what} returned False (control script not running, remote control "
                    f"off, or a timeout){': ' + str(error) if error else ''}"
                )
            self._reconnect()
            if not (retry and attempt == 0):
                raise UR5CommandError(f"UR5 {what} not executed: the RTDE link dropped")
        raise UR5CommandError(f"UR5 {what} failed twice across a reconnect")

    def _stop_quietly(self) -> None:
        _quietly(lambda: self._control.speedStop(STOP_DECEL))

    # --- limits (checked before anything is sent) -------------------------------------------

    def _speed_limit(self) -> float:
        m = self._rig.motion
        return min(max(m.travel_speed, m.approach_speed), UR5_MAX_TOOL_SPEED)

    def _accel_limit(self) -> float:
        m = self._rig.motion
        return min(max(m.travel_accel, m.descent_accel), UR5_MAX_TOOL_ACCEL)

    def _check_in_workspace(self, p: Pose, what: str) -> None:
        values = (p.x, p.y, p.z, p.yaw)
        if not all(math.isfinite(v) for v in values):
            raise WorkspaceLimitError(f"UR5 {what}: non-finite target {p}")
        ws = self._rig.workspace
        if not ws.contains(p.x, p.y, p.z):
            raise WorkspaceLimitError(
                f"UR5 {what}: ({p.x:.4f}, {p.y:.4f}, {p.z:.4f}) is outside the workspace "
                f"x[{ws.x_min}, {ws.x_max}] y[{ws.y_min}, {ws.y_max}] z[{ws.z_min}, {ws.z_max}]"
            )

    def _check_rate(self, name: str, value: float, limit: float, what: str) -> None:
        if not (math.isfinite(value) and 0.0 < value <= limit * (1.0 + 1e-9)):
            raise WorkspaceLimitError(f"UR5 {what}: {name} {value:g} outside (0, {limit:g}]")

    def _check_move(self, target: Pose, speed: float, accel: float) -> None:
        self._check_in_workspace(target, "move")
        self._check_rate("speed", speed, self._speed_limit(), "move")
        self._check_rate("acceleration", accel, self._accel_limit(), "move")

    def _check_yaw_rate(self, start: Pose, target: Pose, speed: float) -> None:
        dyaw = abs(_wrap(target.yaw - start.yaw))
        if dyaw > 1e-9:
            # moveL interpolates orientation with position; a (nearly) pure rotation takes the
            # speed as rad/s. So the yaw rate is speed * dyaw / distance, at most the speed.
            dist = math.dist((start.x, start.y, start.z), (target.x, target.y, target.z))
            rate = speed if dist < 1e-9 else speed * min(1.0, dyaw / dist)
            if rate > self._rig.motion.max_yaw_rate:
                raise WorkspaceLimitError(
                    f"UR5 move: yaw rate {rate:.3g} rad/s above {self._rig.motion.max_yaw_rate}"
                )

    # --- motions ------------------------------------------------------------------------------

    def move_to(self, target: Pose, speed: float, accel: float) -> None:
        self._require_connected()
        self._check_move(target, speed, accel)
        start = self.pose()  # a read: nothing has been sent yet
        self._check_yaw_rate(start, target, speed)
        self._ensure_ready("move")
        tcp = workspace_to_base(target, self._origin)

        def send() -> bool:
            return self._control.moveL(tcp, speed, accel, True)

        self._command("moveL", send, retry=True)
        timeout_s = self._move_timeout(start, target, speed, accel)
        self._in_motion = True
        try:
            self._await_arrival(target, send, timeout_s)
        finally:
            self._in_motion = False

    def _move_timeout(self, start: Pose, target: Pose, speed: float, accel: float) -> float:
        dist = math.dist((start.x, start.y, start.z), (target.x, target.y, target.z))
        rot = abs(_wrap(target.yaw - start.yaw))
        nominal = max(dist, rot) / speed + 2.0 * speed / accel
        return 2.0 * nominal + 2.0

    def _await_arrival(self, target: Pose, resend: Callable[[], bool], timeout_s: float) -> None:
        deadline = self._clock.monotonic() + timeout_s
        previous: Pose | None = None
        while True:
            self._clock.sleep(self._period)
            try:
                self._check_safety("move")
                now = base_to_workspace(self._tcp(), self._origin)
            except _LinkLostError:
                # The script died with the link: reconnect and resend the (absolute) move.
                self._in_motion = False
                self._reconnect()
                self._command("moveL", resend, retry=False)
                self._in_motion = True
                previous = None
                continue
            arrived = (
                math.dist((now.x, now.y, now.z), (target.x, target.y, target.z)) <= ARRIVAL_POS_TOL
                and abs(_wrap(now.yaw - target.yaw)) <= ARRIVAL_YAW_TOL
            )
            steady = previous is not None and (
                math.dist((now.x, now.y, now.z), (previous.x, previous.y, previous.z))
                <= STEADY_STEP
            )
            if arrived and steady:
                return
            previous = now
            if self._clock.monotonic() > deadline:
                _quietly(lambda: self._control.stopL(STOP_DECEL))
                raise UR5CommandError(
                    f"UR5 move did not arrive within {timeout_s:.1f} s (at {now}, target {target})"
                )

    def descend_until_force(
        self, force_n: float, speed: float, accel: float, max_travel: float
    ) -> ContactReading:
        self._require_connected()
        self._check_descent_rates(force_n, speed, accel, max_travel)
        start = self.pose()  # a read: nothing has been sent yet
        self._check_descent_range(start, max_travel)
        self._ensure_ready("descend")
        # Zero off contact: the CB3's force estimate drifts by several newtons between stamps.
        self._command("zeroFtSensor", self._control.zeroFtSensor, retry=True)
        self._clock.sleep(self._period)  # the new offset applies from the next sample on
        self._in_motion = True
        try:
            self._descend(start, force_n, speed, accel, max_travel)
            self._command("speedStop", lambda: self._control.speedStop(STOP_DECEL), retry=False)
            return self._settle(force_n)
        except _LinkLostError:
            self._in_motion = False
            self._reconnect()
            self._stop_quietly()
            raise UR5CommandError(
                "UR5: the RTDE link dropped during the guarded descent (reconnected; the arm "
                "stopped with the control script); retry the stamp"
            ) from None
        except BaseException:
            self._stop_quietly()
            raise
        finally:
            self._in_motion = False

    def _check_descent_rates(
        self, force_n: float, speed: float, accel: float, max_travel: float
    ) -> None:
        m = self._rig.motion
        self._check_rate("descent speed", speed, m.descent_speed, "guarded descent")
        self._check_rate("descent acceleration", accel, self._accel_limit(), "guarded descent")
        self._check_rate("target force", force_n, self._config.max_force_n, "guarded descent")
        if not (math.isfinite(max_travel) and max_travel > 0):
            raise WorkspaceLimitError(f"UR5 guarded descent: max_travel {max_travel:g} <= 0")

    def _check_descent_range(self, start: Pose, max_travel: float) -> None:
        ws = self._rig.workspace
        self._check_in_workspace(start, "guarded descent (start)")
        lowest = start.z - max_travel
        if lowest < ws.z_min - 1e-9:
            raise WorkspaceLimitError(
                f"UR5 guarded descent: could reach z={lowest:.4f}, below z_min={ws.z_min}"
            )

    def _descend(
        self, start: Pose, force_n: float, speed: float, accel: float, max_travel: float
    ) -> None:
        alpha = self._config.force_filter_alpha
        # An exponential filter lags a ramp by (1 - alpha) / alpha samples, and a stop command
        # takes effect about one period later: stop that much early, extrapolating the rise.
        lead = (1.0 - alpha) / alpha + 1.0
        creep = speed * CREEP_SPEED_FRACTION
        stiffness = 0.0
        touch: list[tuple[float, float]] = []  # (z, raw force) during the fast approach
        pressed: list[tuple[float, float]] = []  # (z, filtered force) while approaching
        self._command(
            "speedL", lambda: self._control.speedL([0, 0, -speed, 0, 0, 0], accel, 0.0), retry=False
        )
        creeping = False
        history: list[float] = []
        filtered = self._raw_force()
        deadline = self._clock.monotonic() + max_travel / MIN_CREEP_SPEED + speed / accel + 1.0
        next_tick = self._clock.monotonic()
        while True:
            next_tick += self._period
            self._clock.sleep(max(0.0, next_tick - self._clock.monotonic()))
            self._check_safety("guarded descent")
            raw = self._raw_force()
            if abs(raw) > self._config.max_force_n:
                raise ForceLimitError(
                    f"UR5 guarded descent: {raw:.1f} N above the limit {self._config.max_force_n} N"
                )
            filtered = alpha * raw + (1.0 - alpha) * filtered
            if filtered < -max(5.0, force_n / 2.0):
                raise HardwareError(
                    f"UR5 guarded descent: the force reads {filtered:.1f} N (pulling) while "
                    "pressing down; check UR5Config.force_sign and the payload setting"
                )
            history.append(filtered)
            rise = 0.0
            if creeping and len(history) > SLOPE_WINDOW:
                rise = max(0.0, (history[-1] - history[-1 - SLOPE_WINDOW]) / SLOPE_WINDOW)
            if filtered + rise * lead >= force_n:
                return
            z = self._tcp()[2] - self._origin[2]
            if not creeping:
                touch.append((z, raw))
            if creeping:
                pressed.append((z, filtered))
                if len(pressed) > 2 * SLOPE_WINDOW:
                    # keep the stiffness up to date: a harder layer under the cloth must slow
                    # the approach before the force runs past the target (over 8 samples, so
                    # noise does not ratchet it up)
                    (z0, f0), (z1, f1) = pressed[-1 - 2 * SLOPE_WINDOW], pressed[-1]
                    if z0 - z1 > 1e-6:
                        stiffness = max(stiffness, (f1 - f0) / (z0 - z1))
                wanted = approach_speed(stiffness, force_n - filtered, speed, self._period)
                if abs(wanted - creep) > 0.1 * creep:
                    creep = wanted
                    self._send_descent_speed(creep)
            # switch on the force the slow-down will meet, not the one read: at 125 Hz the
            # reading is a period old and the command acts a period later
            touch_rise = max(0.0, raw - touch[-2][1]) if len(touch) > 1 else 0.0
            if not creeping and raw + touch_rise * lead >= CREEP_START_FRACTION * force_n:
                stiffness = measured_stiffness(touch)
                creep = approach_speed(stiffness, force_n - raw, speed, self._period)
                self._send_descent_speed(creep)
                creeping = True
                # Restart the filter from here: the fast approach left it lagging by several
                # newtons, which the approach's small rise would never reveal in time.
                filtered = raw
                history.clear()
            if z <= start.z - max_travel:
                raise ContactNotFoundError(
                    f"UR5 guarded descent: {filtered:.1f} N after {max_travel * 1000:.1f} mm; "
                    f"target {force_n:g} N not reached"
                )
            if self._clock.monotonic() > deadline:
                raise ContactNotFoundError(
                    f"UR5 guarded descent: timed out at z={z:.4f} with {filtered:.1f} N"
                )

    def _send_descent_speed(self, speed: float) -> None:
        down = [0.0, 0.0, -speed, 0.0, 0.0, 0.0]
        self._command("speedL", lambda: self._control.speedL(down, STOP_DECEL, 0.0), retry=False)

    def _settle(self, force_n: float) -> ContactReading:
        """Let the stop finish and report the mean force measured at rest."""
        stopped_ns = self.now_ns()
        forces: list[float] = []
        for _ in range(SETTLE_PERIODS):
            self._clock.sleep(self._period)
            self._check_safety("guarded descent (settling)")
            raw = self._raw_force()
            if abs(raw) > self._config.max_force_n:
                raise ForceLimitError(f"UR5: {raw:.1f} N after stopping at {force_n:g} N")
            forces.append(raw)
        pose = base_to_workspace(self._tcp(), self._origin)
        return ContactReading(
            pose=pose, force_n=float(np.mean(forces)), timestamp_ns=self.now_ns(),
            stopped_ns=stopped_ns,
        )  # fmt: skip

    # --- recovery -----------------------------------------------------------------------------

    def recover(self) -> None:
        """Unlock a protective stop through the dashboard server and restart the control script.

        The operator must have removed the cause first. An emergency stop cannot be cleared by
        software and raises :class:`ProtectiveStopError` again.
        """
        self._require_connected()
        self._ensure_link()
        if self._receive.isEmergencyStopped():
            raise ProtectiveStopError(
                "UR5 emergency stop engaged: release the e-stop button and reset the robot on "
                "the pendant; software cannot clear it"
            )
        try:
            dash = self._dashboard()
            dash.closeSafetyPopup()
            if self._receive.isProtectiveStopped():
                self._unlock(dash)
                dash.closeSafetyPopup()
        except RuntimeError as err:
            raise UR5CommandError(f"UR5 dashboard server at {self._config.host}: {err}") from err
        # A protective stop ends the RTDE control script; it must run again before commands.
        if not self._control.isProgramRunning():
            self._command("reuploadScript", self._control.reuploadScript, retry=False)
            self._await_script("the protective stop")
        logger.info("UR5: protective stop cleared")

    def _unlock(self, dash: Dashboard) -> None:
        """Ask until the controller releases the stop: it refuses (ur_rtde raises) for 5 s."""
        deadline = self._clock.monotonic() + UNLOCK_WINDOW_S
        while True:
            try:
                dash.unlockProtectiveStop()
                refusal = None
            except RuntimeError as err:
                refusal = err
            self._clock.sleep(self._period)
            if not self._receive.isProtectiveStopped():
                return
            if self._clock.monotonic() > deadline:
                raise ProtectiveStopError(
                    f"UR5: the protective stop did not unlock within {UNLOCK_WINDOW_S} s"
                    f"{': ' + str(refusal) if refusal else ''}"
                )
            self._clock.sleep(UNLOCK_RETRY_S)

    def _await_script(self, after: str) -> None:
        """The control script was sent; commands work only once it runs."""
        deadline = self._clock.monotonic() + SCRIPT_START_TIMEOUT_S
        while not self._control.isProgramRunning():
            if self._clock.monotonic() > deadline:
                raise UR5CommandError(
                    f"UR5: the RTDE control script did not start within "
                    f"{SCRIPT_START_TIMEOUT_S} s after {after} (remote control on?)"
                )
            self._clock.sleep(self._period)

    def _dashboard(self) -> Dashboard:
        if self._dash is None:
            self._dash = self._backend.dashboard(self._config.host)
        if not self._dash.isConnected():
            self._dash.connect()
        return self._dash


def _quietly(call: Callable[[], object]) -> None:
    """Best-effort cleanup: a failing stop or disconnect must not hide the original error."""
    try:
        call()
    except Exception as err:  # cleanup only
        logger.debug("UR5 cleanup call failed: %s", err)


def make_ur5_arm(config: UR5Config, context: RigContext) -> UR5Arm:
    """Registry factory (``hardware.ur5:make_ur5_arm``); fails now if ur_rtde is missing."""
    missing = [
        name
        for name in ("rtde_control", "rtde_receive", "dashboard_client")
        if importlib.util.find_spec(name) is None
    ]
    if missing:
        raise HardwareError(
            f"the UR5 backend needs ur_rtde ({', '.join(missing)} not importable): "
            "pip install 'ssvtp[ur5]'"
        )
    return UR5Arm(config, context.config)
