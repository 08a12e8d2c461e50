"""One passive tactile reading: the collector's stamp (guarded descent to the stamp force, settle,
read, retract) at a chosen point, for the passive tasks' queries.

Unguarded moves stay at the safe height (tallest feature + hover), so only the guarded descent
can meet the surface. The pose reported is the sim's true contact centre where the rig has
ground truth and the measured one otherwise: a query is scored against where the pad really was.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass

from hardware.base import TactileFrame
from hardware.errors import HardwareError
from hardware.registry import Rig
from schemas.geometry import Pose
from tasks.motion import press_at, rise_to, safe_height


@dataclass(frozen=True)
class Touch:
    tactile: TactileFrame
    pose: Pose  # contact centre (true on the sim)
    force_n: float


def retract(rig: Rig) -> None:
    """Straight up to the safe height where the arm is (never down)."""
    rise_to(rig, safe_height(rig))


def press(rig: Rig, x: float, y: float, yaw: float = 0.0) -> Touch:
    """Stamp the tactile sensor at (x, y) with ``yaw`` and read it; the arm ends at safe height.

    Raises :class:`~hardware.errors.ContactNotFoundError` where nothing can be pressed (the
    caller may pick another point) and other hardware errors as they come.
    """
    arm = rig.arm
    try:
        press_at(rig, x, y, yaw)
        arm.wait(rig.config.stamp.settle_s)
        frame = rig.tactile.read()
        force = arm.force()
        truth = rig.capabilities.ground_truth
        pose = truth.true_tactile_pose() if truth is not None else arm.pose()
    except HardwareError:
        # leave the surface if the arm still can; the original fault is what matters
        with contextlib.suppress(HardwareError):
            retract(rig)
        raise
    retract(rig)
    return Touch(frame, pose, force)
