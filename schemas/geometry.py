"""Planar poses of the straight-down tools, in SI units.

Both tools (camera and tactile sensor) look straight down, so a pose is a position in the
``workspace`` frame (origin at a corner of the surface, z up) plus a yaw about z. The tool frame's
x axis points along ``(cos yaw, sin yaw)``. Images follow the tool frame: columns grow along tool
+x, rows grow along tool -y (a top-down view with tool +y at the top of the image).
"""

from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field


class Pose(BaseModel):
    """A straight-down tool pose: position in metres, yaw in radians."""

    model_config = ConfigDict(frozen=True)

    x: float
    y: float
    z: float
    yaw: float = 0.0

    def offset_in_tool(self, dx: float, dy: float, dz: float = 0.0) -> Pose:
        """The pose displaced by (dx, dy, dz) expressed in this pose's tool frame."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return Pose(
            x=self.x + c * dx - s * dy, y=self.y + s * dx + c * dy, z=self.z + dz, yaw=self.yaw
        )

    def with_z(self, z: float) -> Pose:
        return Pose(x=self.x, y=self.y, z=z, yaw=self.yaw)

    def distance_xy(self, other: Pose) -> float:
        return math.hypot(self.x - other.x, self.y - other.y)

    def quaternion_xyzw(self) -> tuple[float, float, float, float]:
        """Orientation as a quaternion for Foxglove: the yaw about z of a tool looking down.

        The tool's optical axis points along workspace -z, which is a rotation of pi about x
        applied after the yaw.
        """
        half = self.yaw / 2.0
        # q = q_yaw(z) * q_flip(x, pi)
        return (math.cos(half), math.sin(half), 0.0, 0.0)


class MountOffset(BaseModel):
    """Position of the tactile sensor's contact centre relative to the camera's optical axis.

    Expressed in the tool (flange) frame, so it turns with the yaw. Metres.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    dx: float = Field(0.0, description="along tool x, metres")
    dy: float = Field(-0.06, description="along tool y, metres")
    dz: float = Field(0.0, description="along z, metres (tactile tip below the camera is negative)")

    def tactile_pose_for_camera(self, camera: Pose) -> Pose:
        """Where the tactile sensor is when the camera is at ``camera``."""
        return camera.offset_in_tool(self.dx, self.dy, self.dz)

    def camera_pose_for_tactile(self, tactile: Pose) -> Pose:
        """Where the camera is when the tactile sensor is at ``tactile``."""
        return tactile.offset_in_tool(-self.dx, -self.dy, -self.dz)
