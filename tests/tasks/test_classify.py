"""Feature classification: canonical and query points really are corners / edges / interiors by
the sim's ground truth, the augmentation count, Table IV's per-class numbers and the runner."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from hardware.sim.world import SimWorld
from schemas.geometry import Pose
from tasks.classify import (
    AUGMENTATIONS,
    CLASSES,
    augmented_views,
    build_classifier,
    canonical_seed_for,
    confusion_summary,
    evaluate_classification,
    labelled_points,
    run_classify,
)
from tasks.perception import Perception
from tasks.scene import make_scene_rig
from tests.training.conftest import publish_tiny

SEED = 1_000_000


@pytest.fixture
def perception(tmp_path: Path) -> Perception:
    publish_tiny(tmp_path / "registry")
    return Perception.from_registry(tmp_path / "registry", "latest", tmp_path / "cache")


def test_points_are_the_class_ground_truth_says() -> None:
    rig = make_scene_rig("towels", SEED)
    truth = rig.capabilities.ground_truth
    world = rig.capabilities.extras["sim_world"]
    assert truth is not None and isinstance(world, SimWorld)
    points = labelled_points(rig, dict.fromkeys(CLASSES, 4), SEED, 1)
    assert [p.label for p in points] == [c for c in CLASSES for _ in range(4)]
    corners = [(f.x, f.y, f.id) for f in world.surface.features if f.kind == "towel_corner"]
    for p in points:
        field = truth.features_under(Pose(x=p.x, y=p.y, z=0.0), 0.016, 0.016)
        kinds = {h.kind for h in field}
        assert {h.object_id for h in field} == {p.towel_id}  # that towel alone
        nearest = min(math.hypot(p.x - x, p.y - y) for x, y, i in corners if i == p.towel_id)
        if p.label == "corner":
            assert nearest <= 0.01
        elif p.label == "edge":
            at = truth.features_under(Pose(x=p.x, y=p.y, z=0.0), 0.0005, 0.0005)
            assert "towel_edge" in {h.kind for h in at} and "towel_corner" not in kinds
            assert nearest > 0.015
        else:
            assert kinds == {"towel"}
    # another seed is another set of points
    again = labelled_points(rig, dict.fromkeys(CLASSES, 4), SEED, 1)
    other = labelled_points(rig, dict.fromkeys(CLASSES, 4), SEED + 1, 1)
    assert again == points and other != points
    assert canonical_seed_for(SEED) != SEED


def test_augmentations_are_the_training_ones(perception: Perception) -> None:
    image = np.random.default_rng(0).integers(0, 255, (256, 256), dtype=np.uint8)
    image[100:156, 120:136] = 255  # a bar, so rotations show
    views = augmented_views(perception, image, 0.125, AUGMENTATIONS, [1, 2])
    size = perception.config.size
    assert views.shape == (100, size, size) and views.dtype == np.uint8
    assert len({v.tobytes() for v in views}) == 100  # every draw differs
    np.testing.assert_array_equal(views, augmented_views(perception, image, 0.125, 100, [1, 2]))
    plain = perception.vision_view(image, 0.125)
    assert not any(np.array_equal(v, plain) for v in views)


def test_confusion_summary_per_class_and_primary_confusor() -> None:
    pairs = [("edge", "edge")] * 3 + [("edge", "corner")] * 2 + [("edge", "interior")]
    pairs += [("corner", "corner")] * 4 + [("interior", "edge"), ("interior", "corner")]
    s = confusion_summary(pairs)
    assert s["n"] == 12 and s["accuracy"] == pytest.approx(7 / 12)
    assert s["per_class"]["edge"] == {"accuracy": 0.5, "n": 6, "primary_confusor": "corner"}
    assert s["per_class"]["corner"]["primary_confusor"] is None
    assert s["per_class"]["interior"]["accuracy"] == 0.0
    assert s["per_class"]["interior"]["primary_confusor"] == "corner"  # a tie: first listed
    assert s["confusion"]["edge"] == {"corner": 2, "edge": 3, "interior": 1}


def test_run_classify_reports_table_iv(perception: Perception, tmp_path: Path) -> None:
    canonical = build_classifier(
        perception, make_scene_rig("towels", SEED + 5), SEED + 5, per_class=1, augmentations=20
    )
    assert canonical.n_embeddings == 3 * 20 and len(canonical.points) == 3
    result = run_classify(
        perception, make_scene_rig("towels", SEED), SEED, tmp_path, n_queries=7, canonical=canonical
    )
    d = result.details
    assert result.task == "classify" and d["n"] == result.readings == 7
    assert [d["per_class"][c]["n"] for c in CLASSES] == [3, 2, 2]
    for c in CLASSES:
        row = d["per_class"][c]
        wrong = {p for p, m in d["confusion"][c].items() if p != c and m > 0}
        assert (row["primary_confusor"] in wrong) if wrong else row["primary_confusor"] is None
    assert result.score == d["accuracy"] and d["canonical_seed"] == SEED + 5
    assert result.figure is not None and cv2.imread(result.figure) is not None


def test_run_classify_builds_its_own_canonical_set(perception: Perception) -> None:
    result = run_classify(perception, make_scene_rig("towels", SEED), SEED, None, n_queries=3)
    d = result.details
    assert d["canonical_embeddings"] == 3 * 4 * AUGMENTATIONS
    assert d["canonical_seed"] == canonical_seed_for(SEED) and result.figure is None
    assert sum(d["per_class"][c]["n"] for c in CLASSES) == 3


def test_evaluate_classification_pools_scenes(perception: Perception) -> None:
    ev = evaluate_classification(perception, n_queries=4, scenes=2, seed=SEED)
    assert ev.n == 4 and len(ev.results) == 2 and ev.canonical_seed == SEED + 2
    assert {r.seed for r in ev.results} == {SEED, SEED + 1}
    assert sum(ev.confusion[c][p] for c in CLASSES for p in CLASSES) == 4
