"""Edge following on the real sim rig: the ellipse baseline follows the S-cable, the SSVTP runner
runs with a tiny checkpoint and refuses one without a rotation network before moving (and the
twin rule on a network trained modulo 180 degrees), and the followed share is measured along
the centreline up to the loss of contact."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from tasks.errors import TaskError
from tasks.follow import run_follow
from tasks.perception import Perception, PerceptionError
from tasks.scene import EVAL_SEED_BASE, make_scene_rig
from tasks.scoring import contact_prefix, followed_share, project_to_line
from tests.tasks.tiny_checkpoints import publish_tiny, publish_tiny_without_rotation
from tests.training.conftest import draft_fields, tiny_config, tiny_networks
from training.registry import Registry
from training.trainer import model_spec


def test_ellipse_baseline_follows_the_s_cable(tmp_path: Path) -> None:
    rig = make_scene_rig("s_cable", EVAL_SEED_BASE)
    result = run_follow(None, rig, trial=0, method="ellipse", out_dir=tmp_path)
    assert result.score is not None and result.score > 0.5
    assert result.details["followed_m"] > 0.08
    assert result.figure is not None and Path(result.figure).exists()


def test_ssvtp_runner_with_a_tiny_checkpoint(tmp_path: Path) -> None:
    publish_tiny(tmp_path / "registry")
    perception = Perception.from_registry(tmp_path / "registry", "latest", tmp_path / "cache")
    rig = make_scene_rig("dress_seam", EVAL_SEED_BASE)
    result = run_follow(perception, rig, trial=1)
    assert result.score is not None and 0.0 <= result.score <= 1.0
    assert result.details["stop_reason"] in ("monitor", "max_distance", "path_end")
    assert result.thresholds["smoothing"] == 0.8 and result.readings >= 1
    assert result.details["half_turn"] == "fold"


def test_a_half_turn_network_is_not_followed_by_the_twin_rule(tmp_path: Path) -> None:
    config = tiny_config(rotation={"period_deg": 180})
    fields = replace(draft_fields(), model=model_spec(config, with_rotation=True).model_dump())
    Registry(tmp_path / "registry").publish(tiny_networks(), fields)
    perception = Perception.from_registry(tmp_path / "registry", "latest", tmp_path / "cache")
    assert perception.checkpoint.manifest.model.rotation_period_deg == 180
    rig = make_scene_rig("s_cable", EVAL_SEED_BASE)
    with pytest.raises(TaskError, match="modulo 180"):
        run_follow(perception, rig, half_turn="twin")
    assert not rig.arm.is_connected
    assert run_follow(perception, rig, trial=0).details["half_turn"] == "fold"


def test_a_checkpoint_without_rotation_network_is_refused_before_moving(tmp_path: Path) -> None:
    publish_tiny_without_rotation(tmp_path / "registry")
    perception = Perception.from_registry(tmp_path / "registry", "latest", tmp_path / "cache")
    rig = make_scene_rig("s_cable", EVAL_SEED_BASE)
    with pytest.raises(PerceptionError, match="no rotation network"):
        run_follow(perception, rig)
    assert not rig.arm.is_connected


def test_followed_share_counts_until_contact_is_lost() -> None:
    line = [(0.0, 0.0), (0.1, 0.0)]
    start = (0.02, 0.0)
    trajectory = [(0.02 + 0.001 * i, 0.0) for i in range(50)]
    touching = [True] * 30 + [False, True] + [False] * 18  # a 1-reading miss is not a loss
    assert contact_prefix(touching) == 32
    followed, share = followed_share(start, trajectory, touching, line)
    assert followed == pytest.approx(0.031)
    assert share == pytest.approx(0.031 / 0.08)
    assert followed_share(start, trajectory, [False] * 50, line) == (0.0, 0.0)
    assert project_to_line([(0.05, 0.01), (0.2, 0.0)], line) == pytest.approx([0.05, 0.1])


@pytest.mark.parametrize("direction", [0.0, 1.0])
def test_side_references_taken_by_the_camera_match_the_shifted_views(direction: float) -> None:
    """The left/right reference views come from the camera moved half a view the other way;
    they show what the digital shift of the centre view shows (inside its unclipped part)."""
    from dataset.augment import AugmentConfig, view
    from tasks.follow import reference_shots
    from tasks.primitives import reference_shifts_mm
    from tasks.sliding import CameraShot, capture_camera, rig_session

    config = AugmentConfig(size=64, geometry=False, color=False)
    rig = make_scene_rig("shirt_seam", EVAL_SEED_BASE)
    with rig_session(rig):
        shot = CameraShot(x=0.25, y=0.25, yaw=0.3, direction=direction)
        centre, left, right = (capture_camera(rig, s) for s in reference_shots(shot, 16.0))
    angle = -np.degrees(direction)
    for frame, shift in zip((left, right), reference_shifts_mm(16.0), strict=True):
        physical = view(frame.image, frame.mm_per_px, config, angle).astype(np.float64)
        digital = view(centre.image, centre.mm_per_px, config, angle, shift).astype(np.float64)
        inside = digital > 0  # the digital shift's black corners are what this avoids
        assert inside.mean() < 1.0 or direction == 0.0
        corr = np.corrcoef(physical[inside], digital[inside])[0, 1]
        assert corr > 0.8, f"shift {shift}: correlation {corr:.2f}"
        assert physical.min() > 0  # a camera frame has no border
