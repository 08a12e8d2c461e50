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


@dataclass(frozen=True)
class Touch:
    tactile: TactileFrame
    pose: Pose  # contact centre (true on the sim)
    force_n: float


def safe_height(rig: Rig) -> float:
    """Lowest TCP height of unguarded moves (the collector's)."""
    ws, stamp = rig.config.workspace, rig.config.stamp
    return ws.table_z + ws.max_feature_height + stamp.hover_height


def retract(rig: Rig) -> None:
    """Straight up to the safe height where the arm is (never down)."""
    pose, motion = rig.arm.pose(), rig.config.motion
    z = safe_height(rig)
    if pose.z < z:
        rig.arm.move_to(pose.with_z(z), motion.approach_speed, motion.travel_accel)


def press(rig: Rig, x: float, y: float, yaw: float = 0.0) -> Touch:
    """Stamp the tactile sensor at (x, y) with ``yaw`` and read it; the arm ends at safe height.

    Raises :class:`~hardware.errors.ContactNotFoundError` where nothing can be pressed (the
    caller may pick another point) and other hardware errors as they come.
    """
    arm, motion, stamp = rig.arm, rig.config.motion, rig.config.stamp
    z = safe_height(rig)
    retract(rig)
    arm.move_to(Pose(x=x, y=y, z=z, yaw=yaw), motion.travel_speed, motion.travel_accel)
    try:
        arm.descend_until_force(
            stamp.force_n,
            motion.descent_speed,
            motion.descent_accel,
            max_travel=z - rig.config.workspace.z_min,
        )
        arm.wait(stamp.settle_s)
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
