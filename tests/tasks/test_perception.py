"""The checkpoint wrapper every runner uses: shapes, unit norms, batching, rotation outputs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dataset.augment import AugmentConfig, contact_image, view
from tasks.perception import Perception, PerceptionError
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
    t = perception.embed_tactile(tac, 0.05, background=tac)
    assert t.shape == (perception.embed_dim,)


def test_a_contact_checkpoint_needs_the_no_contact_frame(perception: Perception) -> None:
    rng = np.random.default_rng(2)
    frame = rng.integers(0, 255, (320, 240, 3), dtype=np.uint8)
    background = rng.integers(0, 255, (320, 240, 3), dtype=np.uint8)
    assert perception.needs_background  # the default training config: contact images
    with pytest.raises(PerceptionError, match="no-contact frame"):
        perception.embed_tactile(frame, 0.05)
    # what the network sees is the contact image: the frame against its background
    own = perception.tactile_view(frame, 0.05, background=background)
    expected = view(contact_image(frame, background, 2.0), 0.05, perception.config, border=128)
    assert np.array_equal(own, expected)
    blank = perception.tactile_view(frame, 0.05, background=frame)
    assert int(np.abs(blank.astype(int) - 128).max()) <= 1  # no contact: mid grey everywhere


def test_rotation_broadcasts_one_tactile_view(perception: Perception) -> None:
    rng = np.random.default_rng(1)
    cam = rng.integers(0, 255, (256, 256), dtype=np.uint8)
    frame = rng.integers(0, 255, (320, 240, 3), dtype=np.uint8)
    tac = perception.tactile_view(frame, 0.05, background=frame)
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
