"""How long the simulated UR5 takes for a move: trapezoidal velocity profiles.

A linear tool move of length d with speed limit v and acceleration a accelerates, cruises and
decelerates: t = d / v + v / a when d >= v^2 / a (the cruise is reached), else the triangle
t = 2 sqrt(d / a). The yaw turns at most at ``max_yaw_rate`` with the same shape (wrist
acceleration ``YAW_ACCEL``); position and yaw are synchronised, so a move lasts the longer of
the two. With ``realtime`` the caller also sleeps that long, to pace a demo to wall-clock time.
"""

from __future__ import annotations

import math
import time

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
