"""Configuration of each hardware backend, one model per implementation.

A backend is chosen by the ``type`` field (its registered name) in the rig configuration; the
hardware package maps each name to a factory that imports the vendor library lazily.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field


class _BackendConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


# --- arms -----------------------------------------------------------------------------------


class SimArmConfig(_BackendConfig):
    """Kinematic UR5 stand-in driven by the simulated world."""

    type: Literal["sim"] = "sim"
    realtime: bool = Field(False, description="pace motions to wall-clock time")
    latency: Literal["none", "cb3", "e_series"] = Field(
        "cb3",
        description="controller latency of the modelled UR5 behind ur_rtde (hardware.sim.timing): "
        "none (an ideal arm), cb3 (125 Hz, the paper's UR5) or e_series (500 Hz)",
    )
    descent_law: Literal["proportional", "creep"] = Field(
        "proportional",
        description="approach law of the modelled driver once in contact, with latency: "
        "hardware.ur5's proportional approach, or the constant creep it used before",
    )


class UR5Config(_BackendConfig):
    """A UR5 (CB3 or e-Series) through ur_rtde."""

    type: Literal["ur5"] = "ur5"
    host: str = Field(..., min_length=1, description="robot controller address")
    frequency_hz: float = Field(125.0, gt=0, le=500, description="RTDE rate: 125 CB3, 500 e-Series")
    force_filter_alpha: float = Field(
        0.3, gt=0, le=1, description="exponential filter on the TCP force (CB3 force is noisy)"
    )
    max_force_n: float = Field(60.0, gt=0, description="abort a guarded descent above this force")
    reconnect_attempts: int = Field(3, ge=0)
    workspace_origin: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.0),
        description="robot base-frame position (m) of the workspace frame's origin; axes parallel",
    )
    force_sign: Literal[1, -1] = Field(
        1,
        description="sign that turns the base-frame TCP force z into pressing-positive "
        "(+1 when the surface pushing the tool up reads +Fz; check once with a hand push)",
    )


ArmConfig = Annotated[SimArmConfig | UR5Config, Field(discriminator="type")]


# --- cameras --------------------------------------------------------------------------------


class SimCameraConfig(_BackendConfig):
    type: Literal["sim"] = "sim"


class WebcamConfig(_BackendConfig):
    """A UVC webcam (Logitech BRIO in the paper) through OpenCV's V4L2 backend."""

    type: Literal["webcam"] = "webcam"
    device: str = Field("/dev/video0", description="V4L2 device path or /dev/v4l/by-id link")
    width: int = Field(1920, gt=0)
    height: int = Field(1080, gt=0)
    fps: float = Field(30.0, gt=0)
    focus: int | None = Field(None, ge=0, description="manual focus value; None keeps autofocus")
    exposure: int | None = Field(None, ge=1, description="manual exposure; None keeps auto")
    crop_px: int = Field(
        320, gt=0, description="side of the square centre crop, before resizing to output_px"
    )
    output_px: int = Field(256, gt=0)
    mm_per_px_at_output: float = Field(
        0.125, gt=0, description="physical scale of the output image, from calibration"
    )
    timeout_s: float = Field(1.0, gt=0)


CameraConfig = Annotated[SimCameraConfig | WebcamConfig, Field(discriminator="type")]


# --- tactile sensors ------------------------------------------------------------------------


class SimTactileConfig(_BackendConfig):
    type: Literal["sim"] = "sim"
    serial: str = "SIM0001"


class DigitConfig(_BackendConfig):
    """A DIGIT sensor through OpenCV's V4L2 backend, found by its serial number."""

    type: Literal["digit"] = "digit"
    serial: str = Field(..., min_length=1, description="serial printed on the sensor, e.g. D20001")
    fps: Literal[30, 60] = 60
    led_intensity: int = Field(
        15, ge=0, le=15, description="every LED colour's level, sent as the vendor library does"
    )
    mm_per_px: float = Field(0.05, gt=0)
    timeout_s: float = Field(1.0, gt=0)
    by_id_dir: str = "/dev/v4l/by-id"


TactileConfig = Annotated[SimTactileConfig | DigitConfig, Field(discriminator="type")]
