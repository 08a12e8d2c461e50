"""The perception primitives on constructed embedding streams with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tasks.primitives import (
    AnomalyDetector,
    ConfirmingTrigger,
    EdgeFollower,
    FeatureSearch,
    FollowCommand,
    HalfTurn,
    KnnClassifier,
    adaptive_search_threshold,
    calibrate_similarity_threshold,
    fold_half_turn,
    localization_heatmap,
    reference_shifts_mm,
    rotation_axis,
    rotation_modes,
)

D = 8


def _unit(v: np.ndarray) -> np.ndarray:
    out: np.ndarray = (v / np.linalg.norm(v, axis=-1, keepdims=True)).astype(np.float32)
    return out


def _around(
    rng: np.random.Generator, centre: np.ndarray, n: int, spread: float = 0.25
) -> np.ndarray:
    """n unit vectors scattered around ``centre`` (cosine to it about 0.8-0.95)."""
    return _unit(centre[None, :] + spread * rng.standard_normal((n, centre.shape[0])))


def _directions(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    """n mutually orthogonal unit directions in R^D."""
    q, _ = np.linalg.qr(rng.standard_normal((D, D)))
    return [q[:, i].astype(np.float32) for i in range(n)]


def _first_stop(detector: AnomalyDetector | FeatureSearch, stream: np.ndarray) -> int | None:
    for i, e in enumerate(stream):
        if detector.update(e).stop:
            return i
    return None


# --- anomaly detection ------------------------------------------------------------------------


def test_anomaly_found_within_its_block() -> None:
    rng = np.random.default_rng(0)
    bg, anomaly = _directions(rng, 2)
    start, length = 100, 30
    stream = np.concatenate(
        [_around(rng, bg, start), _around(rng, anomaly, length), _around(rng, bg, 50)]
    )
    det = AnomalyDetector()
    states = [det.update(e) for e in stream[: start + length]]
    assert all(s.state == "warmup" for s in states[:40])
    assert all(s.state == "normal" for s in states[40:start])
    assert states[start].state == "candidate" and states[start].speed_factor == pytest.approx(0.2)
    stop = next(i for i, s in enumerate(states) if s.stop)
    assert stop == start + 20  # the trigger, then n1 = 20 confirmation readings
    assert start <= stop < start + length
    assert states[stop].state == "confirmed" and states[stop].score < 0.3
    # latched: later readings keep the stop
    assert det.update(stream[-1]).stop


def test_no_false_stop_without_anomaly() -> None:
    rng = np.random.default_rng(1)
    (bg,) = _directions(rng, 1)
    det = AnomalyDetector()
    decisions = [det.update(e) for e in _around(rng, bg, 500, spread=0.35)]
    assert not any(d.stop for d in decisions)
    # a noisy stream may raise a candidate now and then; every one is rejected
    starts = [i for i, d in enumerate(decisions) if d.state == "candidate" and i < 479]
    starts = [i for i in starts if decisions[i - 1].state != "candidate"]
    assert all(decisions[i + 20].state == "rejected" for i in starts)


def test_short_blip_is_rejected_and_sliding_resumes() -> None:
    rng = np.random.default_rng(2)
    bg, other = _directions(rng, 2)
    stream = np.concatenate([_around(rng, bg, 60), _around(rng, other, 5), _around(rng, bg, 60)])
    det = AnomalyDetector()
    decisions = [det.update(e) for e in stream]
    assert not any(d.stop for d in decisions)
    assert decisions[60].state == "candidate"
    assert decisions[60 + 20].state == "rejected" and decisions[80].speed_factor == 1.0
    assert all(d.state == "normal" for d in decisions[81:])


def test_confirmation_readings_do_not_enter_the_window() -> None:
    rng = np.random.default_rng(3)
    bg, other = _directions(rng, 2)
    det = AnomalyDetector(history=10, confirm=4)
    for e in _around(rng, bg, 20):
        det.update(e)
    before = det.window_size
    window_before = det.score(bg)
    for e in _around(rng, other, 3):
        assert det.update(e).state == "candidate"
    assert det.window_size == before
    assert det.score(bg) == pytest.approx(window_before)


def test_warmup_never_fires_even_on_change() -> None:
    rng = np.random.default_rng(4)
    a, b = _directions(rng, 2)
    det = AnomalyDetector(history=40)
    stream = np.concatenate([_around(rng, a, 20), _around(rng, b, 20)])
    assert all(det.update(e).state == "warmup" for e in stream)


def test_bad_inputs_raise_clear_errors() -> None:
    det = AnomalyDetector()
    det.update(np.ones(D, np.float32))
    with pytest.raises(ValueError, match="dimension 4, expected 8"):
        det.update(np.ones(4, np.float32))
    with pytest.raises(ValueError, match="1-D"):
        det.update(np.ones((2, D), np.float32))
    with pytest.raises(ValueError, match="zero vector"):
        det.update(np.zeros(D, np.float32))
    with pytest.raises(ValueError, match="NaN"):
        det.update(np.full(D, np.nan, np.float32))
    with pytest.raises(ValueError, match="confirm"):
        AnomalyDetector(confirm=0)


def test_trigger_median_rule() -> None:
    t = ConfirmingTrigger(threshold=0.5, confirm=4, fire_below=True)
    assert t.update(0.9).state == "normal"
    assert t.update(0.4).state == "candidate"
    # confirmation scores 0.1, 0.9, 0.2, 0.9: median 0.55 >= 0.5 -> rejected
    assert [t.update(s).state for s in (0.1, 0.9, 0.2)] == ["candidate"] * 3
    d = t.update(0.9)
    assert d.state == "rejected" and d.score == pytest.approx(0.55)
    t.update(0.1)
    for s in (0.1, 0.9, 0.2):
        t.update(s)
    d = t.update(0.3)  # median of 0.1, 0.9, 0.2, 0.3 = 0.25 < 0.5
    assert d.state == "confirmed" and d.stop and d.score == pytest.approx(0.25)


# --- feature search ---------------------------------------------------------------------------


def test_search_ignores_distractor_and_finds_query() -> None:
    rng = np.random.default_rng(5)
    bg, distractor, target = _directions(rng, 3)
    query = _unit(target + 0.2 * rng.standard_normal(D))
    blocks = [
        _around(rng, bg, 50),
        _around(rng, distractor, 80),
        _around(rng, bg, 50),
        _around(rng, target, 80, spread=0.15),
        _around(rng, bg, 20),
    ]
    stream = np.concatenate(blocks)
    target_start = 50 + 80 + 50
    stop = _first_stop(FeatureSearch(query), stream)
    assert stop is not None and target_start <= stop < target_start + 80
    # the anomaly detector (the paper's baseline for this task) stops on the distractor
    baseline = _first_stop(AnomalyDetector(), stream)
    assert baseline is not None and 50 <= baseline < 130


def test_search_rejects_short_query_like_blip() -> None:
    rng = np.random.default_rng(6)
    bg, target = _directions(rng, 2)
    stream = np.concatenate([_around(rng, bg, 30), _around(rng, target, 10), _around(rng, bg, 80)])
    search = FeatureSearch(target)
    decisions = [search.update(e) for e in stream]
    assert decisions[30].state == "candidate"
    assert decisions[30 + 60].state == "rejected"
    assert not any(d.stop for d in decisions)
    assert all(d.state != "warmup" for d in decisions)


def test_adaptive_threshold_is_best_reference_minus_margin() -> None:
    rng = np.random.default_rng(7)
    refs = _unit(rng.standard_normal((1000, D)))
    query = refs[17] * 0.9 + 0.1 * refs[3]
    sims = refs @ _unit(query)
    assert adaptive_search_threshold(query, refs) == pytest.approx(sims.max() - 0.2, abs=1e-6)
    top = np.sort(sims)[-400:]
    mean = adaptive_search_threshold(query, refs, reduce="mean")
    assert mean == pytest.approx(top.mean() - 0.2, abs=1e-6)
    # fewer references than top: all of them
    few = adaptive_search_threshold(query, refs[:5], top=400, margin=0.1, reduce="mean")
    assert few == pytest.approx(sims[:5].mean() - 0.1, abs=1e-6)
    with pytest.raises(ValueError, match="dimension"):
        adaptive_search_threshold(query[:4], refs)


# --- edge following ---------------------------------------------------------------------------


def _peaked(bins: int, centre_bin: int, twin: float = 0.0) -> np.ndarray:
    p = np.full(bins, 0.01)
    p[centre_bin] = 1.0
    if twin:
        p[(centre_bin + bins // 2) % bins] = twin
    out: np.ndarray = (p / p.sum()).astype(np.float32)
    return out


def test_smoothing_follows_the_formula() -> None:
    follower = EdgeFollower(smoothing=0.8, initial_heading=0.0)
    cmd = follower.update(_peaked(18, 4), 0.0, 0.0)  # bin 4: 80 degrees
    assert cmd.raw_heading == pytest.approx(math.radians(80), abs=1e-6)
    expected = np.array([0.8 * math.cos(math.radians(80)) + 0.2, 0.8 * math.sin(math.radians(80))])
    assert cmd.heading == pytest.approx(math.atan2(expected[1], expected[0]), abs=1e-6)
    assert math.degrees(cmd.heading) == pytest.approx(66.72, abs=0.01)
    # second step: R^ from the normalised previous R^
    prev = expected / np.linalg.norm(expected)
    cmd2 = follower.update(_peaked(18, 4), 0.0, 0.0)
    r = np.array([math.cos(math.radians(80)), math.sin(math.radians(80))])
    second = 0.8 * r + 0.2 * prev
    assert cmd2.heading == pytest.approx(math.atan2(second[1], second[0]), abs=1e-6)


def test_refined_angle_uses_neighbours() -> None:
    p = np.zeros(18)
    p[[2, 3, 4]] = [0.2, 0.6, 0.2]
    assert rotation_modes(p.astype(np.float32)) == [pytest.approx(math.radians(60))]
    p[[2, 3, 4]] = [0.0, 0.5, 0.5]  # halfway to bin 4, weighted: 60 + 20 * 0.5
    assert rotation_modes(p.astype(np.float32))[0] == pytest.approx(math.radians(70))


def test_centering_picks_the_more_confident_side() -> None:
    probs = _peaked(18, 0)
    centre = float(np.var(probs))
    assert EdgeFollower().update(probs, centre * 2, centre * 1.5).lateral == 1.0
    assert EdgeFollower().update(probs, centre * 1.5, centre * 2).lateral == -1.0
    cmd = EdgeFollower().update(probs, centre / 2, centre / 3)
    assert cmd.lateral == 0.0 and cmd.confidence == pytest.approx(centre)
    # the sliding direction R^ + T: heading 0, lateral left -> +y component
    x, y = FollowCommand(0.0, 1.0, 0.1).direction(0.5)
    assert (x, y) == pytest.approx((1.0, 0.5))
    left, right = reference_shifts_mm(16.0)
    assert left == (0.0, -8.0) and right == (0.0, 8.0)


@pytest.mark.parametrize("half_turn", ["fold", "twin"])
def test_plus_minus_180_resolved_towards_previous_heading(half_turn: HalfTurn) -> None:
    # a symmetric feature: modes at 20 and 200 degrees, the 200 one slightly stronger
    probs = _peaked(18, 10, twin=0.9)  # bin 10 = 200 degrees, twin bin 1 = 20 degrees
    ahead = EdgeFollower(1.0, initial_heading=math.radians(10), half_turn=half_turn)
    assert math.degrees(ahead.update(probs, 0, 0).heading) == pytest.approx(20, abs=1e-4)
    back = EdgeFollower(1.0, initial_heading=math.radians(190), half_turn=half_turn)
    assert math.degrees(back.update(probs, 0, 0).heading) % 360 == pytest.approx(200, abs=1e-4)


def test_weak_twin_turns_back_only_under_the_twin_rule() -> None:
    # the network says 200 degrees, hardly 20; the slide came in at 10 degrees
    lone = _peaked(18, 10, twin=0.3)
    twin = EdgeFollower(1.0, initial_heading=math.radians(10), half_turn="twin")
    assert math.degrees(twin.update(lone, 0, 0).heading) % 360 == pytest.approx(200, abs=1e-4)
    fold = EdgeFollower(1.0, initial_heading=math.radians(10))
    assert math.degrees(fold.update(lone, 0, 0).heading) == pytest.approx(20, abs=1e-4)
    with pytest.raises(ValueError, match="half_turn"):
        EdgeFollower(half_turn="nearest")  # type: ignore[arg-type]


def test_rotation_axis_folds_opposite_bins_together() -> None:
    # 18 bins: 60 and 240 degrees are one axis; together they outweigh a lone 100 degrees
    p = np.zeros(18)
    p[[3, 12, 5]] = [0.3, 0.3, 0.4]
    assert rotation_axis(p.astype(np.float32)) == pytest.approx(math.radians(60), abs=1e-6)
    q, width = fold_half_turn(p.astype(np.float32))
    assert q.shape == (9,) and width == pytest.approx(math.radians(20))
    # refined towards the heavier folded neighbour, across the fold: bins 8 (160) and 9 (180 = 0)
    p = np.zeros(18)
    p[[8, 9]] = [0.4, 0.6]
    assert math.degrees(rotation_axis(p.astype(np.float32))) == pytest.approx(172, abs=1e-4)
    # 9 bins (the authors'): opposites fall between centres, so the folded grid is 20 degrees
    p = np.zeros(9)
    p[5] = 1.0  # 200 degrees -> 20 degrees on the half circle
    q, width = fold_half_turn(p.astype(np.float32))
    assert q.shape == (9,) and width == pytest.approx(math.radians(20))
    assert math.degrees(rotation_axis(p.astype(np.float32))) == pytest.approx(20, abs=1e-4)


def test_follower_rejects_bad_distributions() -> None:
    with pytest.raises(ValueError, match="dimension 9, expected 18"):
        EdgeFollower().update(np.full(9, 1 / 9, np.float32), 0.0, 0.0)
    with pytest.raises(ValueError, match="probability"):
        EdgeFollower().update(np.ones(18, np.float32), 0.0, 0.0)


# --- localization -----------------------------------------------------------------------------


def test_heatmap_max_over_rotations_sums_to_one_and_peaks_at_planted_patch() -> None:
    rng = np.random.default_rng(8)
    h, w, r = 6, 7, 4
    tactile = _unit(rng.standard_normal(D))
    patches = _unit(rng.standard_normal((h, w, r, D)))
    # make every patch dissimilar to the tactile embedding, then plant a match at one rotation
    patches -= (patches @ tactile)[..., None] * tactile * 1.0
    patches = _unit(patches + 0.05 * rng.standard_normal(patches.shape))
    patches[4, 2, 3] = tactile
    heat = localization_heatmap(tactile, patches)
    assert heat.shape == (h, w) and heat.dtype == np.float32
    assert float(heat.sum()) == pytest.approx(1.0, abs=1e-5)
    peak = np.unravel_index(int(np.argmax(heat)), heat.shape)
    assert (int(peak[0]), int(peak[1])) == (4, 2)
    # the planted patch's score is its best rotation: equal to a patch with the match at all R
    all_rot = patches.copy()
    all_rot[4, 2, :] = tactile
    np.testing.assert_allclose(localization_heatmap(tactile, all_rot), heat, atol=1e-6)
    # and the max, not the mean, over rotations decides
    cos = (patches @ tactile).max(axis=2) / 0.1
    expected = np.exp(cos - cos.max())
    np.testing.assert_allclose(heat, expected / expected.sum(), atol=1e-6)
    with pytest.raises(ValueError, match=r"\(H, W, R, d\)"):
        localization_heatmap(tactile, patches[0])


# --- classification ---------------------------------------------------------------------------


def test_knn_recovers_planted_clusters() -> None:
    rng = np.random.default_rng(9)
    centres = _directions(rng, 3)
    names = ["corner", "edge", "interior"]
    emb = np.concatenate([_around(rng, c, 100, 0.3) for c in centres])
    labels = [n for n in names for _ in range(100)]
    knn = KnnClassifier(k=50).fit(emb, labels)
    for c, name in zip(centres, names, strict=True):
        for q in _around(rng, c, 20, 0.2):
            label, shares = knn.predict(q)
            assert label == name
            assert sum(shares.values()) == pytest.approx(1.0)
            assert shares[name] > 0.5


def test_knn_weights_and_k_larger_than_n() -> None:
    e = _unit(np.eye(D, dtype=np.float32)[:3])  # three orthogonal embeddings
    knn = KnnClassifier(k=50).fit(e, ["a", "b", "b"])
    label, shares = knn.predict(e[0])
    # weights (1 + cos) / 2: a -> 1.0, each b -> 0.5; k = 50 > 3 uses all three
    assert label == "a"
    assert shares == pytest.approx({"a": 0.5, "b": 0.5})
    q = _unit(np.array([1.0, 0.2, 0.2, 0, 0, 0, 0, 0], np.float32))
    _, shares = KnnClassifier(k=1).fit(e, ["a", "b", "b"]).predict(q)
    assert shares == {"a": 1.0, "b": 0.0}
    with pytest.raises(ValueError, match="before fit"):
        KnnClassifier().predict(e[0])
    with pytest.raises(ValueError, match="3 embeddings but 2 labels"):
        KnnClassifier().fit(e, ["a", "b"])


# --- threshold calibration --------------------------------------------------------------------


def test_calibration_separates_planted_distributions() -> None:
    rng = np.random.default_rng(10)
    pos = rng.normal(0.75, 0.05, 200)
    neg = rng.normal(0.35, 0.08, 1000)
    t = calibrate_similarity_threshold(pos, neg)
    accuracy = ((pos > t).mean() + (neg <= t).mean()) / 2
    assert 0.45 < t < 0.65 and accuracy > 0.98
    # fully separated: the midpoint of the gap
    assert calibrate_similarity_threshold(np.array([0.8, 0.9]), np.array([0.2, 0.4])) == (
        pytest.approx(0.6)
    )
    # anomaly scores fire below: inferred from the medians, or given
    below = calibrate_similarity_threshold(np.array([0.1, 0.2]), np.array([0.5, 0.7, 0.9]))
    assert below == pytest.approx(0.35)
    given = calibrate_similarity_threshold(
        np.array([0.1, 0.2]), np.array([0.5, 0.7]), fire_above=False
    )
    assert given == pytest.approx(0.35)
    with pytest.raises(ValueError, match="at least one"):
        calibrate_similarity_threshold(np.array([]), neg)
