"""Configuration of the simulated rig: which surface, which nuisances, which faults."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

ScenePreset = Literal[
    "random",  # a collection surface: 5-15 random objects in stable poses
    "knot_3mm",
    "knot_1mm",
    "lump",
    "zipper_towels",
    "dress_ruffle",
    "blouse_button",
    "s_cable",
    "dress_seam",
    "shirt_seam",
    "towels",
]

SCENE_PRESETS: tuple[str, ...] = ScenePreset.__args__  # type: ignore[attr-defined]


# What the ``random`` preset lays out, one draw per object, and how often: relative weights.
# The default is the historical uniform draw (a fabric patch twice as often as anything else).
ObjectKind = Literal[
    "fabric", "garment", "towel", "seam", "button", "zipper", "thread", "cable", "foam",
    "ruffle", "wrinkle", "print", "black_thread", "knotted_thread",
]  # fmt: skip
DEFAULT_OBJECT_RATES: dict[str, float] = {
    "fabric": 2.0, "towel": 1.0, "seam": 1.0, "button": 1.0, "zipper": 1.0, "thread": 1.0,
    "cable": 1.0, "foam": 1.0, "ruffle": 1.0, "wrinkle": 1.0, "print": 1.0, "black_thread": 1.0,
}  # fmt: skip


class SceneConfig(BaseModel):
    """A reproducible surface: the same config and seed always give the same layout.

    ``object_rates`` (``random`` preset only) are the relative rates at which the operator's
    objects are drawn, fixed in the collection config before any training: what the paper's
    operators laid out (garments with seams, buttons and zippers, towels, threads with knots,
    cables, foam with a hidden lump...). A ``garment`` is a fabric panel carrying its own seams
    and a button placket or a zipper; a ``knotted_thread`` is a thread tied in knots of 1-3 mm
    every 15-30 mm (a ``thread`` has at most one).
    """

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    preset: ScenePreset = "random"
    seed: int = Field(0, ge=0)
    size_m: float = Field(0.5, gt=0.05, le=1.0, description="side of the square surface")
    min_objects: int = Field(5, ge=1)
    max_objects: int = Field(15, ge=1)
    object_rates: dict[ObjectKind, float] = Field(
        default_factory=lambda: dict(DEFAULT_OBJECT_RATES),  # type: ignore[arg-type]
        description="relative rate of each kind of object on a random surface",
    )
    max_height_m: float | None = Field(
        0.012,
        gt=0,
        description="random preset: an object is laid out only where the surface then stays "
        "below this height (a stack of towels, a foam block on a ruffle rose above the rig's "
        "max_feature_height, under its safe height); null: no check, the layouts of shards "
        "collected before it",
    )

    @model_validator(mode="after")
    def _rates_and_counts(self) -> SceneConfig:
        if any(rate < 0 for rate in self.object_rates.values()):
            raise ValueError("object_rates must not be negative")
        if not any(rate > 0 for rate in self.object_rates.values()):
            raise ValueError("object_rates needs at least one kind with a positive rate")
        return self


class NuisanceConfig(BaseModel):
    """Nuisances that change between rounds, so sim results do not come from a too-clean world."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    camera_noise_sigma: float = Field(3.0, ge=0, description="grey levels, 0-255")
    camera_gain_range: tuple[float, float] = (0.8, 1.2)
    camera_offset_range: tuple[float, float] = (-12.0, 12.0)
    camera_vignetting: tuple[float, float] = Field((0.05, 0.25), description="edge darkening")
    camera_defocus_px: tuple[float, float] = Field((0.3, 1.0), description="Gaussian sigma range")
    tactile_noise_sigma: float = Field(
        2.5,
        ge=0,
        description="RMS over the channels of the tactile sensor noise, 0-255 levels; its colour "
        "and grain are a real DIGIT's (hardware.sim.tactile.NOISE_*). 2.5 is the measured one",
    )
    tactile_drift_levels: float = Field(4.0, ge=0, description="background drift per round")
    mount_error_m: float = Field(
        0.0005,
        ge=0,
        description="bound on true minus calibrated camera-to-tactile offset; the sim draws the "
        "size per scene in [50 %, 100 %] of it",
    )


class FaultConfig(BaseModel):
    """Fault injection for tests and drills: each is a probability per call, or a forced count."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    protective_stop_p: float = Field(0.0, ge=0, le=1, description="per guarded descent")
    camera_timeout_p: float = Field(0.0, ge=0, le=1, description="per camera read")
    tactile_disconnect_p: float = Field(0.0, ge=0, le=1, description="per tactile read")


class SimConfig(BaseModel):
    """The simulated world behind the sim backends."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    scene: SceneConfig = Field(default_factory=SceneConfig)
    nuisance: NuisanceConfig = Field(default_factory=NuisanceConfig)
    faults: FaultConfig = Field(default_factory=FaultConfig)
    round_seed: int = Field(0, ge=0, description="seeds the per-round nuisances")
