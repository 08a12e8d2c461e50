"""MoCo's momentum encoders and queues of keys: more negatives than a batch holds.

A batch of 256 from 55 training surfaces seldom holds two pairs of one thread or one towel, so
the cross-modal loss is never asked to tell a knot from its own thread or a towel's corner from
its edge. A memory of the last pairs' embeddings (cross-batch memory) collapsed training here
(BENCHMARKS.md "Training quality"): its rows came from an encoder that Adam at 1e-3 had moved on
from within a few steps. MoCo (He et al. 2020) keeps the rows consistent instead: the keys come
from a copy of each encoder that follows it by an exponential moving average of its weights
(``momentum`` a step), so a queue of thousands of keys was made by nearly one network. Touch
and Go's cross-modal version held 16 384.

The loss this serves (:class:`training.losses.ContrastiveLoss`): each vision query against the
tactile keys of its batch (its own pair's is the positive) and the tactile queue, and each
tactile query against the vision keys and queue. The copies, queues and their fill are state of
the run (trained, resumed), never published: the published encoders are the query encoders.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping

import torch
from torch import nn

MODALITIES = ("vision", "tactile")


class MomentumKeys(nn.Module):
    """Momentum copies of the two encoders and one queue of keys for each modality.

    ``keys`` first moves each copy towards its encoder (the first call copies the encoder's
    weights, so a run continued from a parent starts its keys from the parent), then embeds the
    batch without gradients. ``enqueue`` adds a batch's keys after the loss has used the queue.
    """

    queue_vision: torch.Tensor
    queue_tactile: torch.Tensor
    pointer: torch.Tensor
    filled: torch.Tensor
    started: torch.Tensor

    def __init__(
        self, encoders: Mapping[str, nn.Module], size: int, momentum: float, dim: int
    ) -> None:
        super().__init__()
        if size < 1:
            raise ValueError(f"a queue holds at least one key, not {size}")
        if not 0.0 <= momentum < 1.0:
            raise ValueError(f"momentum must be in [0, 1), not {momentum}")
        self.size = size
        self.momentum = momentum
        self.copies = nn.ModuleDict({m: copy.deepcopy(encoders[m]) for m in MODALITIES})
        for parameter in self.copies.parameters():
            parameter.requires_grad_(False)
        for modality in MODALITIES:
            self.register_buffer(f"queue_{modality}", torch.zeros(size, dim))
        self.register_buffer("pointer", torch.zeros((), dtype=torch.long))
        self.register_buffer("filled", torch.zeros((), dtype=torch.long))
        self.register_buffer("started", torch.zeros((), dtype=torch.bool))

    def queue(self, modality: str) -> torch.Tensor:
        """A copy of the keys of ``modality`` queued so far (at most ``size``, in ring order):
        a copy, because the loss keeps it for the backward pass while ``enqueue`` overwrites."""
        stored: torch.Tensor = getattr(self, f"queue_{modality}")
        return stored[: int(self.filled)].clone()

    @torch.no_grad()
    def keys(
        self, encoders: Mapping[str, nn.Module], views: Mapping[str, torch.Tensor]
    ) -> dict[str, torch.Tensor]:
        """Each modality's unit keys of ``views`` by its momentum copy, after the copy's step."""
        for modality in MODALITIES:
            self._follow(encoders[modality], self.copies[modality])
        self.started.fill_(True)
        found: dict[str, torch.Tensor] = {}
        for modality in MODALITIES:
            embedded: torch.Tensor = self.copies[modality](views[modality])
            found[modality] = embedded.detach()
        return found

    def _follow(self, encoder: nn.Module, copy_: nn.Module) -> None:
        rate = 0.0 if not bool(self.started) else self.momentum
        for mine, theirs in zip(copy_.parameters(), encoder.parameters(), strict=True):
            mine.mul_(rate).add_(theirs.detach(), alpha=1.0 - rate)
        if not bool(self.started):
            # batch-norm statistics: the encoder's at the start, then the copy's own (MoCo's)
            for buffer, source in zip(copy_.buffers(), encoder.buffers(), strict=True):
                buffer.copy_(source)

    @torch.no_grad()
    def enqueue(self, keys: Mapping[str, torch.Tensor]) -> None:
        """Add a batch's keys (the same number for each modality), replacing the oldest."""
        n = len(keys["vision"])
        if len(keys["tactile"]) != n:
            raise ValueError("the two modalities' keys must be of one batch")
        keep = min(n, self.size)
        start = int(self.pointer)
        rows = (torch.arange(keep, device=self.pointer.device) + start) % self.size
        for modality in MODALITIES:
            stored: torch.Tensor = getattr(self, f"queue_{modality}")
            stored[rows] = keys[modality][-keep:].to(stored.dtype)
        self.pointer.fill_((start + keep) % self.size)
        self.filled.fill_(min(int(self.filled) + keep, self.size))
