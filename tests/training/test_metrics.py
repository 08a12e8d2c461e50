"""Retrieval and rotation metrics on constructed embeddings and labels."""

from __future__ import annotations

import pytest
import torch

from training.metrics import retrieval_topk, rotation_accuracy, sampled_retrieval


def test_perfect_alignment_scores_one() -> None:
    e = torch.eye(6)
    assert retrieval_topk(e, e) == {
        "v2t_top1": 1.0,
        "v2t_top5": 1.0,
        "t2v_top1": 1.0,
        "t2v_top5": 1.0,
    }


def test_constructed_ranks() -> None:
    # 1-D embeddings (unit "vectors" +-1 would tie); use 2-D unit vectors at chosen angles
    angles = torch.tensor([0.0, 0.5, 1.2, 2.0])  # no ties
    vision = torch.stack([angles.cos(), angles.sin()], dim=1)
    # tactile of pair 0 and 1 swapped: queries 0 and 1 find the other pair's tactile first
    tactile = vision[[1, 0, 2, 3]]
    result = retrieval_topk(vision, tactile, ks=(1, 2))
    assert result["v2t_top1"] == pytest.approx(0.5)
    assert result["v2t_top2"] == pytest.approx(1.0)
    assert result["t2v_top1"] == pytest.approx(0.5)


def test_ties_count_against_the_model() -> None:
    collapsed = torch.ones(10, 4) / 2
    result = retrieval_topk(collapsed, collapsed, ks=(1, 5))
    assert result["v2t_top1"] == 0.0 and result["t2v_top5"] == 0.0


def test_random_embeddings_are_near_chance() -> None:
    g = torch.Generator().manual_seed(0)
    v = torch.nn.functional.normalize(torch.randn(2000, 8, generator=g), dim=1)
    t = torch.nn.functional.normalize(torch.randn(2000, 8, generator=g), dim=1)
    result = sampled_retrieval(v, t, candidates=100)
    assert result["candidates"] == 100
    assert result["v2t_top1"] == pytest.approx(0.01, abs=0.01)
    assert result["v2t_top5"] == pytest.approx(0.05, abs=0.02)


def test_random_draws_of_n_candidates_seeded() -> None:
    e = torch.eye(8)
    # every pair distinct: perfect in any draw; a set smaller than N is one group of its size
    assert sampled_retrieval(e[:7], e[:7], candidates=4)["v2t_top1"] == 1.0
    assert sampled_retrieval(e[:3], e[:3], candidates=100)["candidates"] == 3
    # two look-alike halves: a draw's hit rate depends on which pairs it holds, the seed says
    g = torch.Generator().manual_seed(1)
    v = torch.nn.functional.normalize(torch.randn(300, 8, generator=g), dim=1)
    t = torch.nn.functional.normalize(v + 0.8 * torch.randn(300, 8, generator=g), dim=1)
    same = sampled_retrieval(v, t, 100, draws=20, seed=3)
    assert same == sampled_retrieval(v, t, 100, draws=20, seed=3)
    assert same != sampled_retrieval(v, t, 100, draws=20, seed=4)
    # the mean over draws approaches retrieval among random 100 of the whole set
    one_group = retrieval_topk(v[:100], t[:100])["v2t_top5"]
    assert abs(sampled_retrieval(v, t, 100, draws=200)["v2t_top5"] - one_group) < 0.1


def test_rotation_within_one_bin_wraps_around() -> None:
    labels = torch.tensor([0, 0, 0, 5, 17])
    predicted = torch.tensor([0, 17, 2, 6, 0])
    result = rotation_accuracy(predicted, labels, 18)
    assert result["rotation_top1"] == pytest.approx(1 / 5)
    assert result["rotation_within1"] == pytest.approx(4 / 5)
