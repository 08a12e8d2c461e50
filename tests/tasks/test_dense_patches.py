"""Dense patch embeddings: the same windows as the exact path, turned the same way, and the
same embeddings wherever the windows are the same pixels (up to the window-border effect)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from dataset.augment import prescale
from tasks.dense_patches import (
    dense_patch_embeddings,
    quarter_turns,
    rotate_points,
    snapped_origins,
    split_encoder,
    trunk_stride,
)
from tasks.localize import embed_patches, localization_map, patch_grid
from tasks.overview import Overview, capture_rig_overview
from tasks.perception import Perception
from tasks.scene import make_scene_rig
from tasks.vision_batch import embed_vision_fast
from tests.training.conftest import publish_tiny

REGION = (0.2, 0.28, 0.2, 0.28)


@pytest.fixture(scope="module")
def perception(tmp_path_factory: pytest.TempPathFactory) -> Perception:
    root = tmp_path_factory.mktemp("dense")
    publish_tiny(root / "registry")
    return Perception.from_registry(root / "registry", "latest", root / "cache")


@pytest.fixture(scope="module")
def overview(perception: Perception) -> Overview:
    """A real stitched overview of a scene at the network's scale (half a footprint beyond)."""
    mm = perception.field_mm / perception.config.size
    x0, x1, y0, y1 = REGION
    with make_scene_rig("dress_seam", 1_000_000) as rig:
        return capture_rig_overview(rig, (x0 - 0.008, x1 + 0.008, y0 - 0.008, y1 + 0.008), mm)


def test_a_window_of_the_turned_image_is_the_turned_window() -> None:
    image = np.random.default_rng(0).integers(0, 255, (40, 60), dtype=np.uint8)
    col, row, half = 20.0, 14.0, 5
    window = image[int(row) - half : int(row) + half + 1, int(col) - half : int(col) + half + 1]
    for turns in range(4):
        c, r = rotate_points(np.array([col]), np.array([row]), image.shape, turns)
        turned = np.rot90(image, turns)
        got = turned[
            int(r[0]) - half : int(r[0]) + half + 1, int(c[0]) - half : int(c[0]) + half + 1
        ]
        np.testing.assert_array_equal(got, np.rot90(window, turns))


def test_windows_move_at_most_half_a_cell_onto_the_grid() -> None:
    origins = 40.0 + 80.0 * np.arange(20, dtype=np.float64)
    offset, cells = snapped_origins(origins, 32)
    assert 0 <= offset < 32
    assert np.abs(cells * 32 + offset - origins).max() <= 16
    assert quarter_turns(4) == [0, 1, 2, 3] and quarter_turns(2) == [0, 2]
    assert quarter_turns(3) is None and quarter_turns(8) is None


def test_the_split_encoder_is_the_encoder(perception: Perception) -> None:
    split = split_encoder(perception)
    assert split is not None  # passed its probe against the checkpoint's network
    assert trunk_stride(split, perception.config.size, perception.device) == 16


def test_dense_embeddings_equal_exact_ones_of_the_same_windows(
    perception: Perception, overview: Overview
) -> None:
    split = split_encoder(perception)
    assert split is not None
    size = perception.config.size
    image, mm = prescale(overview.image, overview.mm_per_px, perception.config)
    scaled = replace(overview, image=image, mm_per_px=mm)
    centres = patch_grid(REGION, 0.01)
    dense = dense_patch_embeddings(perception, scaled, centres, 4, split)
    assert dense.shape == (8, 8, 4, perception.embed_dim)
    # the exact encoder on the windows the dense path pooled (on the cell grid), at each turn
    pix = np.array([scaled.to_pixel(float(x), float(y)) for x, y in centres.reshape(-1, 2)])
    stride = 16
    for r, turns in enumerate(quarter_turns(4) or []):
        turned = np.rot90(scaled.image, turns)
        cols, rows = rotate_points(pix[:, 0], pix[:, 1], image.shape, turns)
        dx, jx = snapped_origins(cols + 0.5 - size / 2, stride)
        dy, jy = snapped_origins(rows + 0.5 - size / 2, stride)
        windows = np.stack(
            [
                turned[
                    dy + a * stride : dy + a * stride + size,
                    dx + b * stride : dx + b * stride + size,
                ]
                for a, b in zip(jy, jx, strict=True)
            ]
        )
        exact = embed_vision_fast(perception, windows)
        cos = (exact * dense[:, :, r].reshape(-1, perception.embed_dim)).sum(axis=1)
        assert np.median(cos) >= 0.99, (r, np.percentile(cos, [0, 5, 50]))


def test_embed_patches_picks_dense_where_it_can(perception: Perception, overview: Overview) -> None:
    centres = patch_grid(REGION, 0.02)
    dense, how = embed_patches(perception, overview, centres, 4)
    assert how == "dense"
    exact, how3 = embed_patches(perception, overview, centres, 3)
    assert how3 == "exact" and exact.shape[:3] == (4, 4, 3)
    exact4, how4 = embed_patches(perception, overview, centres, 4, "exact")
    assert how4 == "exact"
    cos = (dense * exact4).sum(axis=-1)
    assert np.median(cos) >= 0.95
    tac = np.random.default_rng(1).integers(0, 255, (320, 240, 3), dtype=np.uint8)
    lmap = localization_map(perception, overview, tac, 0.05, 0.02, 4, region=REGION, background=tac)
    assert lmap.method == "dense" and lmap.shape == (4, 4)
