"""InfoNCE on the batch's vision x tactile similarity matrix, with a fixed or learnable scale.

logits = scale * V T^T for unit-norm rows V (vision) and T (tactile); pair i is row i of both,
so the targets are the diagonal. ``one_sided`` is the paper's formula, CE(logits, diag);
``symmetric`` is the authors' code, (CE(logits) + CE(logits^T)) / 2. See
:class:`schemas.training.LossConfig` for the defaults and why. With ``tactile_self_weight`` a
within-modality term is added: the same InfoNCE between each tactile view and a second view of
its image (SimCLR's), at the same scale.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F  # noqa: N812
from torch import nn

from schemas.training import LossConfig


def info_nce(
    vision: torch.Tensor, tactile: torch.Tensor, scale: torch.Tensor | float, symmetric: bool
) -> torch.Tensor:
    # in float32 whatever autocast did upstream: exp() of fp16 logits loses the small gaps
    logits = scale * (vision.float() @ tactile.float().T)
    targets = torch.arange(logits.shape[0], device=logits.device)
    loss = F.cross_entropy(logits, targets)
    if symmetric:
        loss = (loss + F.cross_entropy(logits.T, targets)) / 2
    return loss


class ContrastiveLoss(nn.Module):
    """The configured InfoNCE; ``log_scale`` is a parameter only when learnable."""

    def __init__(self, config: LossConfig) -> None:
        super().__init__()
        self.symmetric = config.kind == "symmetric"
        self.tactile_self_weight = config.tactile_self_weight
        self.max_log_scale = math.log(config.max_scale)
        log_scale = torch.tensor(math.log(1.0 / config.temperature))
        if config.learnable_temperature:
            self.log_scale = nn.Parameter(log_scale)
        else:
            self.register_buffer("log_scale", log_scale)

    def scale(self) -> torch.Tensor:
        # clamped as CLIP does: an unbounded scale lets the loss blow up on a few easy batches
        return self.log_scale.clamp(max=self.max_log_scale).exp()

    def forward(
        self, vision: torch.Tensor, tactile: torch.Tensor, tactile_2: torch.Tensor | None = None
    ) -> torch.Tensor:
        """The cross-modal InfoNCE, plus ``tactile_self_weight`` times the symmetric one between
        the tactile views and their second views where ``tactile_2`` is given."""
        scale = self.scale()
        loss = info_nce(vision, tactile, scale, self.symmetric)
        if tactile_2 is not None and self.tactile_self_weight > 0:
            loss = loss + self.tactile_self_weight * info_nce(tactile, tactile_2, scale, True)
        return loss
