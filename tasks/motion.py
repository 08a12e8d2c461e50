"""How the task runners move a rig: the collector's heights, and the two placements every task
uses (the camera over a point; the tactile pad stamped onto one).

Unguarded moves stay at the safe height (tallest feature + hover), so only the guarded descent
can meet the surface; the camera images from the collector's camera height.
"""

from __future__ import annotations

from hardware.base import CameraFrame, ContactReading
from hardware.registry import Rig
from schemas.geometry import Pose

CAMERA_SETTLE_S = 0.05  # as the collector: let the arm settle before the camera exposes


def safe_height(rig: Rig) -> float:
    """The lowest TCP height of unguarded moves (the collector's: tallest feature + hover)."""
    ws, stamp = rig.config.workspace, rig.config.stamp
    return ws.table_z + ws.max_feature_height + stamp.hover_height


def imaging_height(rig: Rig) -> float:
    """The TCP height while the camera images (the collector's)."""
    ws, stamp = rig.config.workspace, rig.config.stamp
    return ws.table_z + ws.max_feature_height + stamp.camera_height


def rise_to(rig: Rig, z: float) -> None:
    """Straight up to ``z`` where the arm is (never down), so no later move crosses low."""
    pose = rig.arm.pose()
    if pose.z < z:
        motion = rig.config.motion
        rig.arm.move_to(pose.with_z(z), motion.approach_speed, motion.travel_accel)


def look_at(rig: Rig, x: float, y: float, yaw: float = 0.0) -> CameraFrame:
    """One camera frame with the camera centred over (x, y) at tool yaw ``yaw``, through the
    calibrated mount offset (the collector's placement)."""
    arm, mount, motion = rig.arm, rig.config.mount, rig.config.motion
    z = imaging_height(rig)
    rise_to(rig, z)
    camera_target = Pose(x=x, y=y, z=z - mount.dz, yaw=yaw)
    arm.move_to(
        mount.tactile_pose_for_camera(camera_target).with_z(z),
        motion.travel_speed,
        motion.travel_accel,
    )
    arm.wait(CAMERA_SETTLE_S)
    return rig.camera.read()


def press_at(rig: Rig, x: float, y: float, yaw: float) -> ContactReading:
    """Over (x, y) at the safe height, then the guarded descent to the stamp force."""
    arm, motion, stamp = rig.arm, rig.config.motion, rig.config.stamp
    z = safe_height(rig)
    rise_to(rig, z)
    arm.move_to(Pose(x=x, y=y, z=z, yaw=yaw), motion.travel_speed, motion.travel_accel)
    return arm.descend_until_force(
        stamp.force_n,
        motion.descent_speed,
        motion.descent_accel,
        max_travel=z - rig.config.workspace.z_min,
    )
