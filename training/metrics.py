"""Validation metrics: cross-modal retrieval among N candidates, rotation within one bin.

Retrieval: for each query (a vision embedding, say) the N candidates are the tactile embeddings
of the same N held-out pairs; a hit at k means fewer than k wrong candidates score at least as
high as the right one. Ties count against the model, so a collapsed embedding (all equal) scores
0, not 100%. Chance is k / N.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import torch
from torch import nn

from training.data_contract import check_pair_batch


@torch.no_grad()
def embed_pairs(
    vision: nn.Module,
    tactile: nn.Module,
    batches: Iterable[Any],
    input_size: int,
    device: torch.device,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Vision and tactile embeddings of every pair in ``batches`` (float32, on the CPU, in
    order); (0, 0) tensors when there are none. The networks run in whatever mode they are in."""
    vs, ts = [], []
    for batch in batches:
        pair = check_pair_batch(batch, input_size)
        vs.append(vision(pair["vision"].to(device)).float().cpu())
        ts.append(tactile(pair["tactile"].to(device)).float().cpu())
    if not vs:
        return torch.empty(0, 0), torch.empty(0, 0)
    return torch.cat(vs), torch.cat(ts)


def retrieval_ranks(queries: torch.Tensor, candidates: torch.Tensor) -> torch.Tensor:
    """Per query i, how many wrong candidates j != i have sim(i, j) >= sim(i, i)."""
    sims = queries.float() @ candidates.float().T
    correct = sims.diagonal()[:, None]
    beats = sims >= correct
    beats.fill_diagonal_(False)
    return beats.sum(dim=1)


def retrieval_topk(
    vision: torch.Tensor, tactile: torch.Tensor, ks: tuple[int, ...] = (1, 5)
) -> dict[str, float]:
    """Top-k retrieval both ways among the N = len(vision) pairs given."""
    if vision.shape != tactile.shape or vision.dim() != 2:
        raise ValueError("vision and tactile must be (N, d) embeddings of the same N pairs")
    result: dict[str, float] = {}
    for name, ranks in (
        ("v2t", retrieval_ranks(vision, tactile)),
        ("t2v", retrieval_ranks(tactile, vision)),
    ):
        for k in ks:
            result[f"{name}_top{k}"] = float((ranks < k).float().mean())
    return result


def sampled_retrieval(
    vision: torch.Tensor,
    tactile: torch.Tensor,
    candidates: int,
    draws: int = 50,
    seed: int = 0,
    ks: tuple[int, ...] = (1, 5),
) -> dict[str, float]:
    """Retrieval among ``candidates`` pairs drawn at random (seeded) from those given, averaged
    over ``draws`` draws: the project's one quality protocol (DESIGN.md, "Checkpoints").

    Random draws, not consecutive groups: neighbouring grid points of one round cluster the
    look-alikes, which would make the score depend on the order of the held-out set. The same
    seed draws the same groups, so two checkpoints are scored on identical candidates. A set
    smaller than ``candidates`` is one group of its own size (``candidates`` in the result).
    """
    n = vision.shape[0]
    if n < 2:
        return {}
    group = min(candidates, n)
    generator = torch.Generator().manual_seed(seed)
    totals: dict[str, float] = {}
    rounds = draws if group < n else 1
    for _ in range(rounds):
        pick = torch.randperm(n, generator=generator)[:group]
        for key, value in retrieval_topk(vision[pick], tactile[pick], ks).items():
            totals[key] = totals.get(key, 0.0) + value
    means = {key: total / rounds for key, total in totals.items()}
    means["candidates"] = float(group)
    return means


def circular_bin_distance(a: torch.Tensor, b: torch.Tensor, n_bins: int) -> torch.Tensor:
    diff = torch.remainder(a - b, n_bins)
    return torch.minimum(diff, n_bins - diff)


def rotation_accuracy(
    predicted: torch.Tensor, labels: torch.Tensor, n_bins: int
) -> dict[str, float]:
    """Exact-bin accuracy and accuracy within one bin (circular: bin 0 neighbours bin N_b-1)."""
    if predicted.numel() == 0:
        return {}
    distance = circular_bin_distance(predicted.long(), labels.long(), n_bins)
    return {
        "rotation_top1": float((distance == 0).float().mean()),
        "rotation_within1": float((distance <= 1).float().mean()),
    }
