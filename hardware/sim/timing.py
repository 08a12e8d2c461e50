"""How long the simulated UR5 takes for a move: trapezoidal velocity profiles.

A linear tool move of length d with speed limit v and acceleration a accelerates, cruises and
decelerates: t = d / v + v / a when d >= v^2 / a (the cruise is reached), else the triangle
t = 2 sqrt(d / a). The yaw turns at most at ``max_yaw_rate`` with the same shape (wrist
acceleration ``YAW_ACCEL``); position and yaw are synchronised, so a move lasts the longer of
the two. With ``realtime`` the caller also sleeps that long, to pace a demo to wall-clock time.

:class:`ControllerLatency` adds what a real controller behind ur_rtde costs on top: command
round trips, the wait for motion to start and for arrival to be seen, and the force loop's
reaction time (the sim arm's ``latency`` setting; ``none`` is the ideal arm).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

UR5_MAX_TOOL_SPEED = 1.0  # m/s, UR5 datasheet
UR5_MAX_TOOL_ACCEL = 5.0  # m/s^2, the MotionLimits bound
YAW_ACCEL = 6.0  # rad/s^2, wrist 3


def trapezoid_duration(distance: float, speed: float, accel: float) -> float:
    """Seconds for a rest-to-rest move of ``distance`` under speed and acceleration limits."""
    d = abs(distance)
    if d == 0.0:
        return 0.0
    if speed <= 0 or accel <= 0:
        raise ValueError("speed and acceleration must be positive")
    if d >= speed * speed / accel:
        return d / speed + speed / accel
    return 2.0 * math.sqrt(d / accel)


def trapezoid_position(t: float, distance: float, speed: float, accel: float) -> float:
    """Distance covered after ``t`` seconds of the same profile (for sampling a path)."""
    total = trapezoid_duration(distance, speed, accel)
    d = abs(distance)
    if t >= total:
        return d
    v_peak = min(speed, math.sqrt(d * accel))
    t_acc = v_peak / accel
    if t < t_acc:
        return 0.5 * accel * t * t
    if t < total - t_acc:
        return 0.5 * accel * t_acc * t_acc + v_peak * (t - t_acc)
    rem = total - t
    return d - 0.5 * accel * rem * rem


def wrap_angle(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def move_duration(
    dx: float, dy: float, dz: float, dyaw: float, speed: float, accel: float, max_yaw_rate: float
) -> float:
    """A synchronised linear + yaw move: the longer of the two trapezoids."""
    lin = trapezoid_duration(math.sqrt(dx * dx + dy * dy + dz * dz), speed, accel)
    rot = trapezoid_duration(abs(wrap_angle(dyaw)), max_yaw_rate, YAW_ACCEL)
    return max(lin, rot)


def pace(seconds: float, realtime: bool) -> None:
    """Sleep the simulated duration when pacing to wall-clock time."""
    if realtime and seconds > 0:
        time.sleep(seconds)


# --- controller latency -------------------------------------------------------------------------


@dataclass(frozen=True)
class ControllerLatency:
    """What a real UR5 behind ur_rtde adds to the trapezoids, in control periods.

    Every figure and its source is in BENCHMARKS.md ("Collector", timing table); in brief:

    - ``period_s``: the controller and RTDE rate, 125 Hz on a CB3, 500 Hz on an e-Series
      (Universal Robots' RTDE guide; ur_rtde's examples);
    - ``command_periods``: a non-realtime command (moveL, stopL, zeroFtSensor) through
      ``RTDEControlInterface::sendCommand``: wait until the script reports ready, write the
      registers, the script's main loop takes one command per ``sync()`` (one period), the
      client sees "done" in the next output package, clears, and the script signals ready in
      the period after (ur_rtde's rtde_control_interface.cpp and rtde_control.script); a bare
      RTDE loop-back was measured at 2-3 periods on a UR10e (Universal_Robots_Client_Library
      issue 86);
    - ``motion_start_periods``: an asynchronous moveL runs in a script thread started by that
      command, moving from the next control cycle;
    - ``arrival_periods``: the driver (``hardware.ur5``) polls the pose once a period and
      takes arrival as two successive still samples, each one period old when read;
    - ``reaction_periods``: a force reading is one period old when the driver sees it, and a
      speedL/speedStop it sends in answer acts from the next cycle;
    - ``settle_periods``: the driver averages this many force samples at rest after the stop
      (``hardware.ur5.SETTLE_PERIODS``).
    """

    name: str
    period_s: float
    command_periods: int = 3
    motion_start_periods: int = 1
    arrival_periods: int = 2
    reaction_periods: int = 2
    settle_periods: int = 8

    @property
    def command_s(self) -> float:
        return self.command_periods * self.period_s

    @property
    def move_overhead_s(self) -> float:
        """Command to motion start plus arrival detection, around one linear move."""
        periods = self.command_periods + self.motion_start_periods + self.arrival_periods
        return periods * self.period_s

    @property
    def reaction_s(self) -> float:
        return self.reaction_periods * self.period_s


NO_LATENCY = ControllerLatency("none", 1.0 / 125.0, 0, 0, 0, 0, 0)
CB3 = ControllerLatency("cb3", 1.0 / 125.0)
E_SERIES = ControllerLatency("e_series", 1.0 / 500.0)
LATENCIES = {m.name: m for m in (NO_LATENCY, CB3, E_SERIES)}
