"""The sliding loop on the real sim rig with scripted policies: step spacing at full and 20 %
speed, the press force, robot time against distance / speed, path ends, steering, the guard."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
import pytest

from hardware.registry import Rig
from hardware.sim.backends import SimArm
from schemas.geometry import Pose
from tasks.scene import EVAL_SEED_BASE, make_scene_rig
from tasks.sim_setups import sim_setup, sim_world
from tasks.sliding import (
    Command,
    Policy,
    Reading,
    SlideConfig,
    SlideRecord,
    rig_session,
    slide,
)

START = (0.15, 0.15)  # on the shirt fabric, far from its seam


def _steps(record: SlideRecord) -> npt.NDArray[np.float64]:
    xy = np.array(record.trajectory, dtype=np.float64)
    out: npt.NDArray[np.float64] = np.hypot(*np.diff(xy, axis=0).T)
    return out


def _stop_at(n: int, factor: float = 1.0) -> Policy:
    def policy(reading: Reading) -> Command:
        return Command(stop=reading.index >= n, speed_factor=factor)

    return policy


def _move_overhead_s(rig: Rig) -> float:
    """The sim controller's latency around one move (hardware.sim.timing)."""
    arm = rig.arm
    assert isinstance(arm, SimArm)
    return arm.latency.move_overhead_s


@pytest.fixture
def rig() -> Rig:
    return make_scene_rig("shirt_seam", EVAL_SEED_BASE)


def test_full_speed_steps_are_1mm_at_10hz_and_the_press_is_the_stamp_force(rig: Rig) -> None:
    with rig_session(rig):
        record = slide(rig, START, 0.0, _stop_at(30), [(0.30, 0.15)])
    assert record.stop_reason == "policy"
    assert len(record.readings) == 31
    np.testing.assert_allclose(_steps(record), 0.001, atol=1e-9)
    assert abs(record.press.force_n - rig.config.stamp.force_n) <= 1.0
    forces = np.array([r.force_n for r in record.readings])
    assert abs(forces[0] - 20.0) <= 1.0
    assert np.all((forces > 5.0) & (forces < 30.0)) and abs(np.median(forces) - 20.0) < 6.0
    # robot time ~ distance / speed (each 1 mm move adds v / a of ramps and the frame time, and
    # the controller's latency per move: a step-and-read slide pays it at every step)
    distance = _steps(record).sum()
    overhead = _move_overhead_s(rig)
    assert distance / 0.01 <= record.duration_s <= 1.3 * distance / 0.01 + 31 * overhead
    times = np.diff([r.time_ns for r in record.readings]) / 1e9
    assert np.all(np.abs(times - 0.1 - overhead) < 0.03)  # about 10 Hz of motion
    assert not rig.arm.is_connected  # the session connected it, so it disconnected it


def test_twenty_percent_speed_takes_0_2mm_steps_at_the_same_rate(rig: Rig) -> None:
    with rig_session(rig):
        record = slide(rig, START, 0.0, _stop_at(10, factor=0.2), [(0.30, 0.15)])
    np.testing.assert_allclose(_steps(record), 0.0002, atol=1e-9)
    times = np.diff([r.time_ns for r in record.readings]) / 1e9
    assert np.all(np.abs(times - 0.1 - _move_overhead_s(rig)) < 0.03)


def test_path_end_and_steering(rig: Rig) -> None:
    with rig_session(rig):
        walk = slide(rig, START, 0.0, lambda r: Command(), [(0.17, 0.15)])
        steer = slide(
            rig,
            START,
            0.0,
            lambda r: Command(stop=r.index >= 5, direction=math.pi / 2),
            config=SlideConfig(max_readings=50),
        )
        assert rig.arm.pose().z > 0.01  # retracted after each slide
    assert walk.stop_reason == "path_end"
    assert len(walk.readings) == 21 and walk.trajectory[-1] == pytest.approx((0.17, 0.15))
    end = steer.trajectory[-1]
    assert end == pytest.approx((START[0], START[1] + 0.005), abs=1e-9)


def test_the_guard_restamps_over_a_button_and_keeps_below_the_protective_limit() -> None:
    rig = make_scene_rig("blouse_button", EVAL_SEED_BASE)
    with rig_session(rig):
        button = next(f for f in sim_world(rig).surface.features if f.kind == "button")
        start, end = (button.x - 0.03, button.y), (button.x + 0.03, button.y)
        guarded = slide(rig, start, 0.0, lambda r: Command(), [end])
        plain = slide(
            rig, start, 0.0, lambda r: Command(), [end], config=SlideConfig(restamp_band=None)
        )
    assert guarded.stop_reason == "path_end" and guarded.restamps
    assert max(r.force_n for r in guarded.readings) < 45.0
    # pure position control (the paper's) presses far harder onto a 2-3 mm rigid button
    assert plain.stop_reason == "protective_stop" or max(r.force_n for r in plain.readings) > 45


def test_sim_setups_are_deterministic_per_trial_and_differ_between_trials() -> None:
    rig = make_scene_rig("knot_3mm", EVAL_SEED_BASE)
    a, b, c = (sim_setup("anomaly", rig, t) for t in (0, 0, 1))
    assert a == b and a.start != c.start
    truth = rig.capabilities.ground_truth
    assert truth is not None
    hits = truth.features_under(Pose(x=a.start[0], y=a.start[1], z=0.0, yaw=a.yaw), 0.012, 0.016)
    assert any(h.kind == "thread" for h in hits)  # the slide starts on the thread
    assert not any(h.kind == "knot" for h in hits)  # ... before the knot
