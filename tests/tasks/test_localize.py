"""Contact localisation: map geometry with a random tiny checkpoint, scoring on hand-placed maps,
and the runner on the real sim rig (figure written, deterministic queries)."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from tasks.localize import (
    LocalizationMap,
    evaluate_localization,
    heatmap_figure,
    hit_radius_m,
    localization_map,
    patch_grid,
    patch_views,
    query_points,
    run_localize,
    score_query,
)
from tasks.overview import Overview
from tasks.perception import Perception
from tasks.scene import make_scene_rig
from tasks.vision_batch import embed_vision_fast, fast_vision_encoder
from tests.training.conftest import publish_tiny

SMALL = (0.2, 0.3, 0.2, 0.3)


@pytest.fixture
def perception(tmp_path: Path) -> Perception:
    publish_tiny(tmp_path / "registry")
    return Perception.from_registry(tmp_path / "registry", "latest", tmp_path / "cache")


def _overview(region: tuple[float, float, float, float], mm: float = 0.5) -> Overview:
    x0, x1, y0, y1 = region
    s = mm / 1000
    rng = np.random.default_rng(0)
    shape = (round((y1 - y0) / s), round((x1 - x0) / s))
    return Overview(rng.integers(60, 120, shape, dtype=np.uint8), mm, region)


def test_map_shape_probabilities_and_centres(perception: Perception) -> None:
    ov = _overview((0.1, 0.16, 0.2, 0.25))
    tac = np.random.default_rng(1).integers(0, 255, (320, 240, 3), dtype=np.uint8)
    no_contact = np.random.default_rng(2).integers(0, 255, (320, 240, 3), dtype=np.uint8)
    lmap = localization_map(
        perception, ov, tac, 0.05, stride_m=0.01, rotations=4, background=no_contact
    )
    # default region: the overview less half a footprint (8 mm) on every side
    assert lmap.region == pytest.approx((0.108, 0.152, 0.208, 0.242))
    assert lmap.shape == (3, 4) and lmap.centres.shape == (3, 4, 2)
    assert float(lmap.probs.sum()) == pytest.approx(1.0, abs=1e-5)
    assert (lmap.probs > 0).all() and lmap.similarity.shape == (3, 4)
    # north-up like the overview, one stride apart, centred on the region
    assert np.allclose(np.diff(lmap.centres[..., 0], axis=1), 0.01)
    assert np.allclose(np.diff(lmap.centres[..., 1], axis=0), -0.01)
    assert lmap.centres[..., 0].mean() == pytest.approx(0.13)
    assert lmap.centres[..., 1].mean() == pytest.approx(0.225)
    given = localization_map(
        perception, ov, tac, 0.05, 0.01, 2, region=(0.11, 0.15, 0.21, 0.24), background=no_contact
    )
    assert given.shape == (3, 4) and given.rotations == 2
    assert len(lmap.top(5)) == 5 and lmap.top(1)[0][:2] == lmap.argmax()


def test_patches_are_cut_where_their_centres_are(perception: Perception) -> None:
    ov = _overview((0.0, 0.06, 0.0, 0.06))
    bright = ov.image.copy()
    col, row = ov.to_pixel(0.035, 0.015)  # a bright 6 mm square in one cell
    bright[round(row) - 6 : round(row) + 6, round(col) - 6 : round(col) + 6] = 255
    ov = Overview(bright, ov.mm_per_px, ov.region)
    centres = patch_grid((0.0, 0.06, 0.0, 0.06), 0.01)
    views, _ = patch_views(perception, ov, centres, rotations=4)
    means = views.reshape(6, 6, 4, -1).mean(axis=(2, 3))
    r, c = np.unravel_index(np.argmax(means), means.shape)
    assert tuple(centres[r, c]) == pytest.approx((0.035, 0.015))
    # each rotation is the warped view Perception makes at that angle (counter-clockwise)
    v = views.reshape(36, 4, *views.shape[1:])[r * 6 + c]
    crop = ov.crop(0.035, 0.015, 0.016 * math.sqrt(2) + 4 * ov.pitch_m)
    for k in range(4):
        warped = perception.vision_view(crop, ov.mm_per_px, 90.0 * k)
        assert np.abs(warped.astype(int) - v[k].astype(int)).max() <= 1
    turned = perception.vision_view(crop, ov.mm_per_px, 90.0).astype(int)
    assert np.abs(turned - np.rot90(v[0]).astype(int)).max() <= 1


def test_fast_embeddings_equal_the_checkpoints(perception: Perception) -> None:
    rng = np.random.default_rng(2)
    size = perception.config.size
    views = rng.integers(0, 255, (7, size, size), dtype=np.uint8)
    assert fast_vision_encoder(perception) is not None  # the folded copy passed its probe
    fast = embed_vision_fast(perception, views)
    plain = perception.embed_vision_views(list(views))
    np.testing.assert_allclose(fast, plain, atol=1e-5)


def _hand_map(stride: float = 0.01) -> LocalizationMap:
    centres = patch_grid((0.0, 0.1, 0.0, 0.1), stride)
    h, w = centres.shape[:2]
    probs = np.full((h, w), 1.0, np.float32)
    probs[2, 7] = 50.0  # argmax at (0.075, 0.075)
    probs[5, 5] = 10.0  # second at (0.055, 0.045)
    probs[8, 1] = 5.0  # third at (0.015, 0.015)
    probs /= probs.sum()
    return LocalizationMap(probs, probs, centres, stride, 4, (0.0, 0.1, 0.0, 0.1))


def test_scoring_rules_on_hand_placed_maps() -> None:
    lmap = _hand_map()
    assert hit_radius_m(0.016, 0.01) == pytest.approx(0.008)
    exact = score_query(lmap, (0.075, 0.075), 0.016)
    assert exact.top1 and exact.top5 and exact.rank == 1 and exact.error_cm == pytest.approx(0)
    # 7 mm off on a diagonal from the argmax centre: still inside its 8 mm
    near = score_query(lmap, (0.075 + 0.005, 0.075 - 0.005), 0.016)
    assert near.top1 and near.error_cm == pytest.approx(math.hypot(0.5, 0.5))
    # the third patch: rank 3 -> top-5 but not top-1; error to the argmax
    third = score_query(lmap, (0.015, 0.015), 0.016)
    assert (third.rank, third.top1, third.top5) == (3, False, True)
    assert third.error_cm == pytest.approx(math.hypot(6.0, 6.0))
    # a touch far from all three peaks ranks behind them (ties broken in grid order)
    far = score_query(lmap, (0.095, 0.005), 0.016)
    assert far.rank > 5 and not far.top5
    assert far.chance_top1 == pytest.approx(1 / 100)
    # between four centres (7.07 mm from each): all four cover it
    middle = score_query(lmap, (0.05, 0.05), 0.016)
    assert middle.chance_top1 == pytest.approx(4 / 100) and middle.rank == 2
    # a grid coarser than the footprint widens the radius to half its diagonal
    assert hit_radius_m(0.016, 0.03) == pytest.approx(0.03 * math.sqrt(2) / 2)


def test_heatmap_figure_marks_the_touch_in_orange() -> None:
    ov = _overview((0.0, 0.1, 0.0, 0.1), mm=0.25)
    fig = heatmap_figure(ov, _hand_map(), touch=(0.03, 0.07, 0.3))
    assert fig.shape == (400, 400, 3)
    col, row = ov.to_pixel(0.03, 0.07)
    around = fig[round(row) - 40 : round(row) + 40, round(col) - 40 : round(col) + 40]
    b, g, r = (around[..., i].astype(int) for i in range(3))
    assert ((r > 200) & (g > 100) & (g < 180) & (b < 60)).sum() > 50
    # the heat multiplies the value channel: the argmax cell is brighter than a cold one
    hot = fig[round(ov.to_pixel(0.075, 0.075)[1]), round(ov.to_pixel(0.075, 0.075)[0])]
    cold = fig[round(ov.to_pixel(0.095, 0.005)[1]), round(ov.to_pixel(0.095, 0.005)[0])]
    assert int(hot.max()) > int(cold.max())


def test_query_points_are_deterministic_and_inside() -> None:
    with make_scene_rig("blouse_button", 7) as rig:
        draw_a, draw_b = query_points(rig, SMALL, 3), query_points(rig, SMALL, 3)
        a = [draw_a() for _ in range(8)]
        b = [draw_b() for _ in range(8)]
    assert a == b
    assert all(0.212 <= x <= 0.288 and 0.212 <= y <= 0.288 for x, y, _ in a)
    assert any(label.startswith("button") for _, _, label in a)


def test_run_localize_scores_queries_and_writes_pngs(
    perception: Perception, tmp_path: Path
) -> None:
    result = run_localize(
        perception, make_scene_rig("blouse_button", 7), 3, tmp_path, queries=2, region=SMALL
    )
    assert result.task == "localize" and result.success is None and result.readings == 2
    d = result.details
    assert d["map_shape"] == [10, 10] and d["n"] == 2 and len(d["queries"]) == 2
    assert 0.0 <= d["top1"] <= d["top5"] <= 1.0 and result.score == d["median_error_cm"]
    assert result.figure is not None and len(d["figures"]) == 2
    png = cv2.imread(result.figure)
    assert png is not None and png.shape[2] == 3
    one = run_localize(perception, make_scene_rig("dress_seam", 7), 4, None, region=SMALL)
    assert isinstance(one.success, bool) and one.figure is None


def test_evaluate_localization_pools_queries(perception: Perception) -> None:
    ev = evaluate_localization(
        perception, n_queries=3, presets=("dress_seam", "s_cable"), region=SMALL
    )
    assert ev.n == 3 and set(ev.per_preset) == {"dress_seam", "s_cable"}
    assert ev.per_preset["dress_seam"]["n"] == 2 and len(ev.results) == 2
    assert 0.0 <= ev.top1 <= ev.top5 <= 1.0 and ev.median_error_cm >= 0.0
