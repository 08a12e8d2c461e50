"""The rig a task runs on: the configured rig, with the sim's scene set to a task preset.

A real rig ignores the scene (the operator lays out the garment); on the sim the preset and seed
choose the layout, and seeds for evaluation come from a range the collector never draws.
"""

from __future__ import annotations

from hardware.registry import Rig, make_rig
from schemas.rig import RigConfig
from schemas.sim import SCENE_PRESETS, SceneConfig
from tasks.errors import TaskError

# The collector only lays out "random" surfaces, so a task preset's layout is never a training
# layout whatever its seed; evaluation seeds still come from their own range, for reports.
EVAL_SEED_BASE = 1_000_000


def even_shares(total: int, parts: int) -> list[int]:
    """``total`` queries dealt over ``parts`` scenes or classes: equal shares, the first
    ``total % parts`` one more."""
    return [total // parts + (1 if i < total % parts else 0) for i in range(parts)]


def scene_rig_config(preset: str, seed: int, base: RigConfig | None = None) -> RigConfig:
    """``base`` (default: the sim rig) with its sim scene set to ``preset`` at ``seed``."""
    if preset not in SCENE_PRESETS:
        raise TaskError(f"unknown scene preset {preset!r}; known: {', '.join(SCENE_PRESETS)}")
    if seed < 0:
        raise TaskError(f"seed must be >= 0, got {seed}")
    base = base or RigConfig()
    scene = SceneConfig.model_validate({"preset": preset, "seed": seed})  # checked above
    sim = base.sim.model_copy(update={"scene": scene, "round_seed": seed})
    return base.model_copy(update={"sim": sim})


def make_scene_rig(preset: str, seed: int, base: RigConfig | None = None) -> Rig:
    """A (not yet connected) rig for one task run."""
    return make_rig(scene_rig_config(preset, seed, base))
