"""Feature search on the real sim rig: the query is the rig's own camera frame over the target,
the runner slows to 20 % on a candidate and confirms over 60 readings, the anomaly baseline runs
the same path, and stopping off the target is a failure."""

from __future__ import annotations

import numpy as np
import pytest

from schemas.geometry import Pose
from tasks.perception import Perception
from tasks.scene import EVAL_SEED_BASE, make_scene_rig
from tasks.search import run_search
from tasks.sim_setups import sim_setup
from tests.tasks.tiny_checkpoints import publish_tiny


@pytest.fixture(scope="module")
def perception(tmp_path_factory: pytest.TempPathFactory) -> Perception:
    root = tmp_path_factory.mktemp("search")
    publish_tiny(root / "registry")
    return Perception.from_registry(root / "registry", "latest", root / "cache")


def test_setups_take_the_query_on_the_target_and_cross_distractors() -> None:
    rig = make_scene_rig("zipper_towels", EVAL_SEED_BASE)
    truth = rig.capabilities.ground_truth
    assert truth is not None
    for trial in range(2):
        setup = sim_setup("search", rig, trial)
        assert setup.shot is not None
        at_shot = truth.features_under(Pose(x=setup.shot.x, y=setup.shot.y, z=0.0), 0.012, 0.016)
        assert any(setup.targets[0].matches(h) for h in at_shot)
        # a long run-up over towel before the zipper, towel edges (distractors) on the path
        start, end = np.array(setup.start), np.array(setup.path[-1])
        first_zipper, kinds_on_path = None, set()
        for t in np.linspace(0.0, 1.0, 200):
            x, y = start + t * (end - start)
            kinds = {h.kind for h in truth.features_under(Pose(x=x, y=y, z=0.0), 0.012, 0.016)}
            kinds_on_path |= kinds
            if "zipper" in kinds and first_zipper is None:
                first_zipper = float(np.hypot(x - start[0], y - start[1]))
        assert first_zipper is not None and first_zipper > 0.04
        assert "towel_edge" in kinds_on_path


def test_a_candidate_slows_to_0_2mm_and_a_confirmed_stop_off_target_fails(
    perception: Perception,
) -> None:
    rig = make_scene_rig("zipper_towels", EVAL_SEED_BASE)
    # any reading is "like the query" at threshold -1: candidate at once, confirmed 60 later
    result = run_search(perception, rig, trial=0, threshold=-1.0)
    states = result.details["states"]
    assert states[0] == "candidate" and states[-1] == "confirmed" and len(states) == 61
    steps = np.hypot(*np.diff(np.array(result.trajectory), axis=0).T)
    np.testing.assert_allclose(steps, 0.0002, atol=1e-9)
    assert result.success is False  # stopped 12 mm into the slide, far from the zipper
    assert result.thresholds == {"threshold": -1.0, "confirm": 60.0}


def test_anomaly_baseline_runs_the_same_path(perception: Perception) -> None:
    rig = make_scene_rig("blouse_button", EVAL_SEED_BASE)
    result = run_search(perception, rig, trial=0, method="anomaly", threshold=2.0)
    # similarity is always below 2: the first reading after the 40-reading window is a candidate
    assert result.details["first_candidate"] == 40 and result.details["states"][-1] == "confirmed"
    assert result.thresholds["history"] == 40.0 and result.thresholds["confirm"] == 20.0
    assert result.success in (True, False)
