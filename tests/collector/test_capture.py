"""The capture routine on the sim rig with the controller-latency model: nothing moves unguarded
below the safe height, every stamp lands within tolerance, and the settle counts from the stop."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from collector.capture import CaptureRoutine
from collector.grid import plan_round
from hardware.base import ContactReading
from hardware.registry import make_rig
from schemas.collector import CollectorConfig
from schemas.geometry import Pose
from schemas.rig import RigConfig

Motion = tuple[str, Pose, Pose]


def _recording_rig(latency: str) -> tuple[Any, list[Motion]]:
    rig = make_rig(RigConfig.model_validate({"arm": {"type": "sim", "latency": latency}}))
    arm = rig.arm
    motions: list[Motion] = []
    move, descend = arm.move_to, arm.descend_until_force

    def move_to(target: Pose, speed: float, accel: float) -> None:
        start = arm.pose()
        move(target, speed, accel)
        motions.append(("move", start, arm.pose()))

    def descend_until_force(*args: Any, **kwargs: Any) -> ContactReading:
        start = arm.pose()
        reading = descend(*args, **kwargs)
        motions.append(("guarded", start, arm.pose()))
        return reading

    arm.move_to = move_to  # type: ignore[method-assign]
    arm.descend_until_force = descend_until_force  # type: ignore[method-assign]
    return rig, motions


@pytest.mark.parametrize("latency", ["cb3", "none"])
def test_nothing_moves_unguarded_below_the_safe_height(tmp_path: Path, latency: str) -> None:
    rig, motions = _recording_rig(latency)
    config = CollectorConfig(data_dir=tmp_path)
    with rig:
        routine = CaptureRoutine(rig, config)
        points = plan_round(config.grid, 5)[:12]
        captures = [routine.capture(p, 1) for p in points]
    safe = routine.safe_z
    assert len(captures) == 12
    guarded = [m for m in motions if m[0] == "guarded"]
    assert len(guarded) == 12
    for kind, start, end in motions:
        low = min(start.z, end.z) < safe - 1e-9
        if kind == "guarded":
            assert start.z >= safe - 1e-9 and (end.x, end.y) == (start.x, start.y)
        elif low:
            # only straight up out of a stamp: never sideways, never down, below the safe height
            assert (end.x, end.y) == pytest.approx((start.x, start.y), abs=1e-9)
            assert end.z > start.z, (start, end)


def test_stamps_with_cb3_latency_land_within_tolerance(tmp_path: Path) -> None:
    rig, _ = _recording_rig("cb3")
    config = CollectorConfig(data_dir=tmp_path)
    stamp = rig.config.stamp
    with rig:
        routine = CaptureRoutine(rig, config)
        for point in plan_round(config.grid, 6)[:20]:
            capture = routine.capture(point, 1)
            assert abs(capture.force_n - stamp.force_n) <= stamp.force_tolerance_n
            assert capture.quality.fresh_frames


def test_settle_counts_from_the_stop(tmp_path: Path) -> None:
    """With latency the driver's force reading at rest is part of the settle, not added to it:
    from the stop to the tactile exposure is the settle plus one frame, no more."""
    rig = make_rig(RigConfig())
    config = CollectorConfig(data_dir=tmp_path)
    arm = rig.arm
    stops: list[int] = []
    descend = arm.descend_until_force

    def recorded(*args: Any, **kwargs: Any) -> ContactReading:
        reading = descend(*args, **kwargs)
        assert reading.stopped_ns is not None and reading.stopped_ns < reading.timestamp_ns
        stops.append(reading.stopped_ns)
        return reading

    arm.descend_until_force = recorded  # type: ignore[method-assign]
    with rig:
        capture = CaptureRoutine(rig, config).capture(plan_round(config.grid, 7)[0], 1)
    gap_s = (capture.tactile.timestamp_ns - stops[0]) / 1e9
    assert gap_s == pytest.approx(rig.config.stamp.settle_s + 1 / 60, abs=1e-6)
