"""Rig configuration: which backends, the calibrated mount, workspace and motion limits."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, model_validator

from schemas.geometry import MountOffset
from schemas.hardware import (
    ArmConfig,
    CameraConfig,
    SimArmConfig,
    SimCameraConfig,
    SimTactileConfig,
    TactileConfig,
)
from schemas.sim import SimConfig


class Workspace(BaseModel):
    """The box the tool centre point may visit, in the workspace frame (metres).

    Larger than the 0.5 m surface: with the camera over an edge point, the tactile sensor (the
    tool centre point) hangs a mount offset beyond it.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    x_min: float = -0.1
    x_max: float = 0.6
    y_min: float = -0.1
    y_max: float = 0.6
    z_min: float = Field(-0.005, description="lowest tactile contact height (below the table top)")
    z_max: float = 0.25
    table_z: float = Field(0.0, description="height of the bare table top under the surface")
    max_feature_height: float = Field(0.012, gt=0, description="tallest thing on the table, m")

    @model_validator(mode="after")
    def _ordered(self) -> Workspace:
        for lo, hi in (("x_min", "x_max"), ("y_min", "y_max"), ("z_min", "z_max")):
            if getattr(self, lo) >= getattr(self, hi):
                raise ValueError(f"workspace {lo} must be smaller than {hi}")
        return self

    def contains(self, x: float, y: float, z: float) -> bool:
        return (
            self.x_min <= x <= self.x_max
            and self.y_min <= y <= self.y_max
            and self.z_min <= z <= self.z_max
        )


class MotionLimits(BaseModel):
    """Speeds and accelerations for each kind of move, within the UR5's limits.

    Sources: UR5 tool speed limit 1 m/s (UR5 datasheet); the collector's defaults stay well below
    it (travel acceleration 2.5 m/s^2, within ur_rtde's moveL range; its default is 1.2: the
    short moves between grid points never reach cruise, so acceleration sets their time).
    Guarded descent speed bounds the force overshoot: at 20 mm/s and a 125 Hz force loop the
    arm travels 0.16 mm per control period, and with a CB3's two periods of reaction a faster
    descent overshoots 20 N +- 1 N on stiff spots (30 mm/s: 27 N at 100 N/mm on the driver's
    fake).
    """

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    travel_speed: float = Field(0.25, gt=0, le=1.0, description="m/s between grid points")
    travel_accel: float = Field(2.5, gt=0, le=5.0, description="m/s^2")
    approach_speed: float = Field(0.1, gt=0, le=1.0, description="m/s for short vertical moves")
    descent_speed: float = Field(0.02, gt=0, le=0.1, description="m/s during guarded descent")
    descent_accel: float = Field(0.5, gt=0, le=5.0)
    max_yaw_rate: float = Field(3.14, gt=0, le=3.2, description="rad/s (UR5 wrist 3: 180 deg/s)")


class StampConfig(BaseModel):
    """How a tactile reading is taken."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    force_n: float = Field(20.0, gt=0, le=50, description="stamp until this normal force")
    force_tolerance_n: float = Field(1.0, gt=0, description="accepted deviation from force_n")
    hover_height: float = Field(
        0.001, gt=0, description="metres above the tallest feature where the guarded descent starts"
    )
    settle_s: float = Field(0.3, ge=0, description="wait after reaching force before reading")
    camera_height: float = Field(0.02, gt=0, description="tactile-tip height while imaging")


class RigConfig(BaseModel):
    """Everything that describes one physical (or simulated) rig."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    arm: ArmConfig = Field(default_factory=SimArmConfig)
    camera: CameraConfig = Field(default_factory=SimCameraConfig)
    tactile: TactileConfig = Field(default_factory=SimTactileConfig)
    mount: MountOffset = Field(default_factory=MountOffset)
    workspace: Workspace = Field(default_factory=Workspace)
    motion: MotionLimits = Field(default_factory=MotionLimits)
    stamp: StampConfig = Field(default_factory=StampConfig)
    sim: SimConfig = Field(
        default_factory=SimConfig, description="the simulated world, used by sim backends only"
    )

    @model_validator(mode="after")
    def _sim_layouts_below_the_safe_height(self) -> RigConfig:
        bound = self.sim.scene.max_height_m
        if bound is not None and bound > self.workspace.max_feature_height:
            raise ValueError(
                f"rig.sim.scene.max_height_m ({bound} m) is above "
                f"rig.workspace.max_feature_height ({self.workspace.max_feature_height} m): "
                "the collector's unguarded moves could meet what the sim lays out"
            )
        return self

    @property
    def is_sim(self) -> bool:
        return self.arm.type == "sim"
