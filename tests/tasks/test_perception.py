"""The checkpoint wrapper every runner uses: shapes, unit norms, batching, rotation outputs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dataset.augment import AugmentConfig, view
from tasks.perception import Perception
from tests.training.conftest import publish_tiny


@pytest.fixture
def perception(tmp_path: Path) -> Perception:
    publish_tiny(tmp_path / "registry")
    return Perception.from_registry(tmp_path / "registry", "latest", tmp_path / "cache")


def test_embeddings_are_unit_vectors_and_batching_matches_single(perception: Perception) -> None:
    rng = np.random.default_rng(0)
    cams = [rng.integers(0, 255, (256, 256), dtype=np.uint8) for _ in range(5)]
    views = [perception.vision_view(c, 0.125) for c in cams]
    assert views[0].shape == (perception.config.size, perception.config.size)
    batch = perception.embed_vision_views(views)
    assert batch.shape == (5, perception.embed_dim)
    np.testing.assert_allclose(np.linalg.norm(batch, axis=1), 1.0, atol=1e-5)
    single = perception.embed_camera(cams[2], 0.125)
    np.testing.assert_allclose(single, batch[2], atol=1e-5)
    tac = rng.integers(0, 255, (320, 240, 3), dtype=np.uint8)
    t = perception.embed_tactile(tac, 0.05)
    assert t.shape == (perception.embed_dim,)


def test_rotation_broadcasts_one_tactile_view(perception: Perception) -> None:
    rng = np.random.default_rng(1)
    cam = rng.integers(0, 255, (256, 256), dtype=np.uint8)
    tac = perception.tactile_view(rng.integers(0, 255, (320, 240, 3), dtype=np.uint8), 0.05)
    views = [perception.vision_view(cam, 0.125, angle) for angle in (0.0, 90.0, 180.0)]
    pred = perception.rotation(views, [tac])
    assert pred.probs.shape == (3, 18)
    np.testing.assert_allclose(pred.probs.sum(1).numpy(), 1.0, atol=1e-5)


def test_rotated_view_is_the_rotated_image() -> None:
    img = np.zeros((256, 256), np.uint8)
    img[:, 120:136] = 255  # a vertical bar through the centre
    cfg = AugmentConfig(size=64, geometry=False, color=False)
    upright = view(img, 0.125, cfg)
    turned = view(img, 0.125, cfg, angle_deg=90.0)
    assert upright[:, 30:34].mean() > 200 and upright[30:34, :].mean() < 80
    assert turned[30:34, :].mean() > 200 and turned[:, 30:34].mean() < 80
