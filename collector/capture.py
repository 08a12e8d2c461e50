"""One aligned visuo-tactile sample at one grid point.

Camera over the jittered point -> grayscale frame -> move by the calibrated mount offset so the
tactile sensor is over the same spot -> guarded descent to the stamp force -> settle -> tactile
frame -> retract. Unguarded moves never go below the safe height (tallest feature plus hover), so
an unexpected object can only meet a guarded descent; the drivers slow the descent themselves once
the pad touches, so the stop lands within tolerance without a slow approach all the way.

Every sample is validated before it may be stored: force in range, frames exposed after the motion
ended, and (where the rig has ground truth) the tactile centre within tolerance of the camera
centre. A failed check raises :class:`SampleRejectedError`; hardware faults propagate as
:class:`~hardware.errors.HardwareError` so the daemon can fault and prompt.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass

from collector.grid import GridPoint
from hardware.base import CameraFrame, TactileFrame
from hardware.errors import ContactNotFoundError, HardwareError
from hardware.registry import Rig
from schemas.collector import CollectorConfig
from schemas.errors import SsvtpError
from schemas.geometry import Pose
from schemas.shards import QualityFlags

# Let the arm's vibration die out before the camera exposes (UR5 settles in well under 0.1 s
# after a short linear move at these speeds).
CAMERA_SETTLE_S = 0.05


class SampleRejectedError(SsvtpError):
    """The sample failed validation; nothing of it may be stored as good."""


@dataclass(frozen=True)
class Capture:
    point: GridPoint
    camera: CameraFrame
    tactile: TactileFrame
    camera_pose: Pose
    tactile_pose: Pose
    force_n: float
    quality: QualityFlags


class CaptureRoutine:
    def __init__(self, rig: Rig, config: CollectorConfig) -> None:
        self.rig = rig
        self.config = config
        ws = rig.config.workspace
        stamp = rig.config.stamp
        self.safe_z = ws.table_z + ws.max_feature_height + stamp.hover_height
        self.image_z = ws.table_z + ws.max_feature_height + stamp.camera_height

    def background(self) -> TactileFrame:
        """The round's no-contact tactile frame, taken at the safe height."""
        arm = self.rig.arm
        pose = arm.pose()
        motion = self.rig.config.motion
        arm.move_to(
            pose.with_z(max(pose.z, self.safe_z)), motion.approach_speed, motion.travel_accel
        )
        return self.rig.tactile.read_background(self.config.background_frames)

    def capture(self, point: GridPoint, attempt: int) -> Capture:
        rig = self.rig
        arm, mount, motion, stamp = rig.arm, rig.config.mount, rig.config.motion, rig.config.stamp
        truth = rig.capabilities.ground_truth

        # 1. camera over the jittered point
        camera_target = Pose(x=point.x, y=point.y, z=self.image_z - mount.dz, yaw=point.yaw)
        arm.move_to(
            mount.tactile_pose_for_camera(camera_target).with_z(self.image_z),
            motion.travel_speed,
            motion.travel_accel,
        )
        arm.wait(CAMERA_SETTLE_S)
        still_since = arm.now_ns()
        camera = rig.camera.read()
        camera_pose = mount.camera_pose_for_tactile(arm.pose())
        true_camera = truth.true_camera_pose() if truth is not None else None

        # 2. tactile sensor over the same spot, then the two-phase guarded stamp
        tactile_target = Pose(x=point.x, y=point.y, z=self.safe_z, yaw=point.yaw)
        arm.move_to(tactile_target, motion.travel_speed, motion.travel_accel)
        try:
            # down to the workspace floor at most; the driver slows itself once in contact
            contact = arm.descend_until_force(
                stamp.force_n,
                motion.descent_speed,
                motion.descent_accel,
                max_travel=self.safe_z - rig.config.workspace.z_min,
            )
            # the settle counts from the stop; the driver's own force reading at rest is part of it
            at_rest_s = (arm.now_ns() - (contact.stopped_ns or arm.now_ns())) / 1e9
            arm.wait(max(0.0, stamp.settle_s - at_rest_s))
            pressed_since = arm.now_ns()
            tactile = rig.tactile.read()
            force = arm.force()
            true_tactile = truth.true_tactile_pose() if truth is not None else None
        except ContactNotFoundError as err:
            # nothing to stamp here (a hole, an edge, a too-soft spot): a bad point, not a fault;
            # the daemon faults if it happens point after point
            self._retract()
            raise SampleRejectedError(str(err)) from err
        except HardwareError:
            # leave the surface if the arm still can, so a fault does not leave the pad pressed;
            # the original fault is what the operator must see
            with contextlib.suppress(HardwareError):
                self._retract()
            raise
        self._retract()

        # 3. validate before anything may be stored
        force_ok = abs(force - stamp.force_n) <= stamp.force_tolerance_n
        fresh = camera.timestamp_ns >= still_since and tactile.timestamp_ns >= pressed_since
        alignment_error: float | None = None
        aligned: bool | None = None
        if true_camera is not None and true_tactile is not None:
            alignment_error = true_camera.distance_xy(true_tactile)
            aligned = alignment_error <= self.config.alignment_tolerance_m
        quality = QualityFlags(
            force_ok=force_ok,
            aligned=aligned,
            fresh_frames=fresh,
            attempts=attempt,
            alignment_error_m=alignment_error,
        )
        problems = []
        if not force_ok:
            problems.append(
                f"force {force:.2f} N is outside {stamp.force_n} +- {stamp.force_tolerance_n} N"
            )
        if not fresh:
            problems.append("a frame was exposed before the motion ended")
        if aligned is False and alignment_error is not None:
            problems.append(
                f"tactile centre is {alignment_error * 1000:.2f} mm from the camera "
                f"centre (tolerance {self.config.alignment_tolerance_m * 1000:.2f} mm)"
            )
        if problems:
            raise SampleRejectedError("; ".join(problems))
        return Capture(point, camera, tactile, camera_pose, contact.pose, force, quality)

    def _retract(self) -> None:
        """Straight up to the safe height: away from the surface, so at travel speed."""
        arm, motion = self.rig.arm, self.rig.config.motion
        pose = arm.pose()
        if pose.z < self.safe_z:
            arm.move_to(pose.with_z(self.safe_z), motion.travel_speed, motion.travel_accel)
