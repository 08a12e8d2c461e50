"""Small real sim worlds on presets (no mocks)."""

from __future__ import annotations

from pathlib import Path

import pytest

from hardware.registry import Rig, make_rig
from hardware.sim.world import SimWorld
from schemas.rig import RigConfig
from schemas.sim import FaultConfig, NuisanceConfig, SceneConfig, SimConfig

# the repository's parent holds shared/data/digit (real DIGIT frames; never shipped)
REAL_DIGIT_DIR = (Path(__file__).resolve().parents[3] / "../shared/data/digit").resolve()


def rig_config(
    preset: str = "random", seed: int = 0, nuisance: NuisanceConfig | None = None,
    faults: FaultConfig | None = None,
) -> RigConfig:  # fmt: skip
    return RigConfig(
        sim=SimConfig(
            scene=SceneConfig.model_validate({"preset": preset, "seed": seed}),
            nuisance=nuisance or NuisanceConfig(),
            faults=faults or FaultConfig(),
        )
    )


def world_for(preset: str = "random", seed: int = 0, **kw: object) -> SimWorld:
    return SimWorld(rig_config(preset, seed, **kw))  # type: ignore[arg-type]


@pytest.fixture
def sim_rig() -> Rig:
    rig = make_rig(rig_config("knot_3mm", 1))
    rig.connect()
    return rig
