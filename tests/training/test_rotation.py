"""Rotation bins, the network's stem and head, and inference on constructed distributions."""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np
import pytest
import torch
from torch import nn

from dataset.augment import AugmentConfig, turn_views, view
from schemas.training import RotationConfig, angle_to_bin, bin_center
from training.rotation import (
    StackedRotationNet,
    TurnScanRotationNet,
    confidence,
    direction,
    fold_half_turn_logits,
    predict,
    predict_from_probs,
    predicted_bins,
    rotation_loss,
)

N = 18
W = 2 * math.pi / N


def test_bins_are_centred_on_multiples_of_the_width() -> None:
    assert angle_to_bin(0.0, N) == 0
    assert angle_to_bin(-0.01, N) == 0  # just below zero is still bin 0, not bin 17
    assert angle_to_bin(W * 0.49, N) == 0
    assert angle_to_bin(W * 0.51, N) == 1
    assert angle_to_bin(2 * math.pi - 0.01, N) == 0
    assert angle_to_bin(math.pi, N) == 9
    for k in range(N):
        assert angle_to_bin(bin_center(k, N), N) == k


def one_hot(k: int) -> torch.Tensor:
    p = torch.zeros(N)
    p[k] = 1.0
    return p


def test_one_hot_gives_the_centre_and_the_largest_confidence() -> None:
    pred = predict_from_probs(one_hot(4))
    assert pred.angle.item() == pytest.approx(4 * W, abs=1e-6)
    assert pred.best_bin.item() == 4
    uniform = torch.full((1, N), 1 / N)
    assert confidence(uniform).item() == pytest.approx(0.0, abs=1e-9)
    # population variance of a one-hot over N bins: (1/N)(1 - 1/N)
    assert pred.confidence.item() == pytest.approx((1 / N) * (1 - 1 / N), rel=1e-5)
    assert pred.confidence.item() > confidence(torch.softmax(torch.randn(1, N), -1)).item()


def test_direction_is_weighted_by_the_best_bin_and_its_neighbours() -> None:
    p = torch.zeros(N)
    p[5], p[6], p[4], p[12] = 0.5, 0.3, 0.1, 0.1  # bin 12 is not a neighbour: ignored
    angle, best = direction(p[None])
    expected = (0.1 * 4 * W + 0.5 * 5 * W + 0.3 * 6 * W) / 0.9
    assert best.item() == 5
    assert angle.item() == pytest.approx(expected, abs=1e-6)


def test_direction_wraps_across_zero() -> None:
    p = torch.zeros(N)
    p[0], p[N - 1], p[1] = 0.6, 0.4, 0.0
    angle, _ = direction(p[None])
    expected = -0.4 * W  # towards bin 17, i.e. just below 2 pi
    assert angle.item() == pytest.approx(2 * math.pi + expected, abs=1e-5)


def test_regnet_rotation_net_has_a_six_channel_stem_and_n_bins() -> None:
    net = StackedRotationNet(RotationConfig(), init_weights=False)
    first = next(m for m in net.modules() if isinstance(m, nn.Conv2d))
    assert first.in_channels == 6
    head: Any = net.backbone.fc
    assert head[-1].out_features == 18


def test_tiny_rotation_net_predicts_a_distribution() -> None:
    net = StackedRotationNet(RotationConfig(backbone="tiny", bins=9), init_weights=False)
    pred = predict(net, torch.rand(3, 1, 32, 32), torch.rand(3, 3, 32, 32))
    assert pred.probs.shape == (3, 9)
    assert torch.allclose(pred.probs.sum(-1), torch.ones(3))
    assert ((pred.angle >= 0) & (pred.angle < 2 * math.pi)).all()
    assert net.training  # predict() restores the mode it found


def test_turn_views_adds_turns_as_the_view_geometry_does() -> None:
    rng = np.random.default_rng(0)
    image = np.asarray(cv2.GaussianBlur(rng.uniform(0, 255, (256, 256)), (0, 0), 3), np.uint8)
    config = AugmentConfig(size=64, geometry=False, color=False)
    disc = (np.hypot(*np.mgrid[-31.5:32.5, -31.5:32.5]) < 28)[None, None]
    for a, b in ((0.0, 40.0), (30.0, -70.0), (200.0, 100.0)):
        at_a = torch.from_numpy(view(image, 0.125, config, angle_deg=a)).float()[None, None]
        turned = turn_views(at_a, torch.tensor([b]), config)
        direct = torch.from_numpy(view(image, 0.125, config, angle_deg=a + b)).float()[None, None]
        err = (turned - direct).abs()[torch.from_numpy(disc)]
        assert float(err.mean()) < 2.0, (a, b)  # levels: resampling twice against once


def test_turn_scan_scores_each_bin_by_turning_the_tactile_view_back() -> None:
    torch.manual_seed(0)
    net = TurnScanRotationNet(RotationConfig(backbone="tiny", bins=9), init_weights=False)
    net.eval()
    smooth = torch.nn.functional.avg_pool2d(torch.rand(2, 4, 40, 40), 9, 1)  # 32 x 32
    vision, tactile = smooth[:, :1], smooth[:, 1:]
    with torch.no_grad():
        logits = net(vision, tactile)
        # turning the tactile view by one bin moves every score one bin along (not back)
        one_bin = turn_views(tactile, torch.full((2,), 40.0), AugmentConfig(size=32))
        shifted = net(vision, one_bin)
    assert logits.shape == (2, 9)
    spread = float(logits.max() - logits.min())
    along = float((shifted[:, 1:] - logits[:, :-1]).abs().max())
    back = float((shifted[:, :-1] - logits[:, 1:]).abs().max())
    assert along < 0.35 * spread and along < 0.5 * back
    pred = predict(net, vision, tactile)
    assert torch.allclose(pred.probs.sum(-1), torch.ones(2))


def test_folding_puts_a_bin_and_its_opposite_together() -> None:
    logits = torch.randn(5, N)
    folded = torch.softmax(fold_half_turn_logits(logits), dim=-1)
    p = torch.softmax(logits, dim=-1)
    assert folded.shape == (5, N // 2)
    assert torch.allclose(folded, p[:, : N // 2] + p[:, N // 2 :], atol=1e-6)


def test_the_half_turn_loss_does_not_see_the_sense() -> None:
    logits = torch.randn(6, N)
    labels = torch.tensor([0, 3, 8, 9, 12, 17])
    opposite = (labels + N // 2) % N
    half = rotation_loss(logits, labels, 180)
    assert torch.allclose(half, rotation_loss(logits, opposite, 180))
    full = rotation_loss(logits, labels, 360)
    assert not torch.allclose(full, rotation_loss(logits, opposite, 360))
    # a network sure of the opposite bin is right on the half turn, wrong on the full one
    sure = torch.full((1, N), -10.0)
    sure[0, 12] = 10.0
    assert float(rotation_loss(sure, torch.tensor([3]), 180)) < 1e-3
    assert float(rotation_loss(sure, torch.tensor([3]), 360)) > 10
    best, label, circle = predicted_bins(sure, torch.tensor([3]), 180)
    assert (int(best), int(label), circle) == (3, 3, N // 2)
    best, label, circle = predicted_bins(sure, torch.tensor([3]), 360)
    assert (int(best), int(label), circle) == (12, 3, N)


def test_a_half_turn_period_needs_an_even_number_of_bins() -> None:
    assert RotationConfig().period_deg == 360
    assert RotationConfig(bins=18, period_deg=180).period_deg == 180
    with pytest.raises(ValueError, match="even number of bins"):
        RotationConfig(bins=9, period_deg=180)
