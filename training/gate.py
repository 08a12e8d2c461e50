"""The rule that decides whether a watched run's candidate replaces the latest version.

What it compares: the score ``retrieval_top1_mean`` = mean of v2t_top1 and t2v_top1 (cross-modal
retrieval among ``validation.candidates`` pairs, both directions: the two retrievals the tasks
use), for the parent (the latest version) and the candidate (trained from the parent's weights
on the new dataset version), both computed by :func:`evaluate_retrieval` on the same held-out
rounds of the NEW dataset version, with no augmentation, in the same order. Publish when
``candidate >= parent - tolerance``. Chance is 1/N, so both scores mean the same thing.

Evaluating the parent again (instead of reading its manifest) matters: its manifest's figures
were measured on an older, smaller held-out set and are not comparable.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn
from torch.utils.data import DataLoader, Dataset

from schemas.training import ValidationConfig
from training.metrics import embed_pairs, sampled_retrieval

SCORE = "retrieval_top1_mean"
DEFAULT_TOLERANCE = 0.02  # two points of top-1: about the noise of a few hundred held-out pairs


@dataclass(frozen=True)
class Decision:
    publish: bool
    parent: float | None
    candidate: float
    tolerance: float
    reason: str


def score(metrics: Mapping[str, float]) -> float:
    if "v2t_top1" not in metrics or "t2v_top1" not in metrics:
        raise KeyError("retrieval metrics v2t_top1 and t2v_top1 are needed to compare versions")
    return (metrics["v2t_top1"] + metrics["t2v_top1"]) / 2.0


def decide(
    parent: Mapping[str, float] | None, candidate: Mapping[str, float], tolerance: float
) -> Decision:
    """``parent`` None: nothing to regress from (the first version); publish."""
    new = score(candidate)
    if parent is None:
        return Decision(True, None, new, tolerance, f"first version ({SCORE} {new:.3f})")
    old = score(parent)
    if new >= old - tolerance:
        return Decision(
            True,
            old,
            new,
            tolerance,
            f"{SCORE} {new:.3f} >= parent {old:.3f} - tolerance {tolerance:.3f}",
        )
    return Decision(
        False,
        old,
        new,
        tolerance,
        f"regressed: {SCORE} {new:.3f} < parent {old:.3f} - tolerance {tolerance:.3f}",
    )


def as_asked(parent: Mapping[str, float] | None, candidate: Mapping[str, float]) -> Decision:
    """An explicit continuation (``ssvtp train --from``): publish, with both scores said."""
    new = score(candidate)
    old = score(parent) if parent is not None else None
    against = f", parent {old:.3f}" if old is not None else ""
    return Decision(True, old, new, 0.0, f"continued as asked ({SCORE} {new:.3f}{against})")


@torch.no_grad()
def evaluate_retrieval(
    vision: nn.Module,
    tactile: nn.Module,
    dataset: Dataset[Any],
    validation: ValidationConfig,
    input_size: int,
    device: torch.device | None = None,
) -> dict[str, float]:
    """Top-1/top-5 both ways among ``validation.candidates`` held-out pairs drawn as the
    trainer's validation draws them (the same seed: the same groups for parent and candidate)."""
    device = device or torch.device("cpu")
    was = [(m, m.training) for m in (vision, tactile)]
    for module, _ in was:
        module.eval().to(device)
    try:
        batches = DataLoader(dataset, batch_size=256, shuffle=False)
        v, t = embed_pairs(vision, tactile, batches, input_size, device)
    finally:
        for module, training in was:
            module.train(training)
    metrics = sampled_retrieval(v, t, validation.candidates, validation.draws, validation.seed)
    if "v2t_top1" in metrics:
        metrics[SCORE] = score(metrics)
    return metrics
