"""The rotation network and its inference: a distribution over N_b bins, confidence, direction.

Two networks, both h(vision, tactile) -> logits over N_b bins of the tactile view's rotation
relative to the vision view (bin k: turned by k * 360 / N_b degrees, counter-clockwise):

- ``turn_scan`` (:class:`TurnScanRotationNet`, default): one orientation-sensitive encoder per
  modality (a backbone's convolutional trunk, no pooling, a 1 x 1 projection to a few channels)
  maps each view to a feature map; the tactile view is turned back by every bin's angle, and
  bin k's logit is the cosine similarity of the vision map and the k-th turned tactile map,
  times a learnt scale. The network only has to learn what matches across the modalities when
  the views are aligned; the turns are given. Only the inscribed disc of each view is seen, so a
  turn neither adds nor removes content.
- ``stacked`` (:class:`StackedRotationNet`, the authors' code): [vision replicated to 3
  channels, tactile] stacked into 6 channels: the backbone's first convolution is replaced by a
  6-channel one, its classifier by an MLP to N_b logits. With ImageNet weights the new stem
  starts as the old one applied to both images, halved, so the first activations keep their
  scale.

Inference follows the paper and the authors' code: confidence is the variance of the predicted
distribution over bins (a peaked distribution has a large variance, a flat one zero), and the
direction is the probability-weighted average of the best bin's centre and its two neighbours'
(circular, so bin 0 and bin N_b - 1 are neighbours).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import cast

import torch
from torch import nn

from dataset.augment import AugmentConfig, turn_views
from schemas.training import Initialisation, RotationConfig, bin_width
from training.models import build_backbone, load_pretrained, trunk_and_head


def _replace_first_conv(module: nn.Module, in_channels: int) -> None:
    """Swap the first Conv2d of ``module`` for one taking ``in_channels`` (weights tiled)."""
    for parent in module.modules():
        for name, child in parent.named_children():
            if isinstance(child, nn.Conv2d):
                old = child
                new = nn.Conv2d(
                    in_channels,
                    old.out_channels,
                    old.kernel_size,  # type: ignore[arg-type]
                    old.stride,  # type: ignore[arg-type]
                    old.padding,  # type: ignore[arg-type]
                    bias=old.bias is not None,
                )
                with torch.no_grad():
                    repeats = math.ceil(in_channels / old.in_channels)
                    tiled = old.weight.repeat(1, repeats, 1, 1)[:, :in_channels]
                    new.weight.copy_(tiled * (old.in_channels / in_channels))
                    if old.bias is not None and new.bias is not None:
                        new.bias.copy_(old.bias)
                setattr(parent, name, new)
                return
    raise ValueError("the backbone has no Conv2d to replace")


class StackedRotationNet(nn.Module):
    """h(vision, tactile) -> logits over N_b rotation bins, from the two images stacked."""

    def __init__(self, config: RotationConfig, init_weights: bool = True) -> None:
        super().__init__()
        self.n_bins = config.bins
        self.backbone, features = build_backbone(config.backbone)
        self.initialisation: Initialisation | None = None  # for the checkpoint manifest
        if init_weights:
            what = f"{config.backbone} rotation net"
            self.initialisation = load_pretrained(
                self.backbone, config.pretrained, config.backbone, what
            )
        _replace_first_conv(self.backbone, 6)
        self.backbone.fc = nn.Sequential(
            nn.Linear(features, config.hidden),
            nn.ReLU(inplace=True),
            nn.Linear(config.hidden, config.bins),
        )

    @staticmethod
    def stack(vision: torch.Tensor, tactile: torch.Tensor) -> torch.Tensor:
        return torch.cat([vision.expand(-1, 3, -1, -1), tactile], dim=1)

    def forward(self, vision: torch.Tensor, tactile: torch.Tensor) -> torch.Tensor:
        return cast(torch.Tensor, self.backbone(self.stack(vision, tactile)))


class _MapEncoder(nn.Module):
    """A backbone's trunk and a 1 x 1 projection: a view -> one unit vector of its feature map,
    cell by cell (orientation and layout kept)."""

    def __init__(self, config: RotationConfig, init_weights: bool, what: str) -> None:
        super().__init__()
        backbone, _ = build_backbone(config.backbone)
        self.initialisation: Initialisation | None = None
        if init_weights:
            self.initialisation = load_pretrained(
                backbone, config.pretrained, config.backbone, what
            )
        parts = trunk_and_head(backbone)
        if parts is None:  # pragma: no cover - every backbone of BackboneName splits
            raise ValueError(f"the {config.backbone} backbone has no trunk to compare maps of")
        self.trunk, head = parts
        self.project = nn.Conv2d(head.in_features, config.map_channels, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return nn.functional.normalize(self.project(self.trunk(x)).flatten(1), dim=-1)


class TurnScanRotationNet(nn.Module):
    """h(vision, tactile) -> logits over N_b rotation bins, by scanning the tactile view's turns
    (module docstring)."""

    def __init__(self, config: RotationConfig, init_weights: bool = True) -> None:
        super().__init__()
        self.n_bins = config.bins
        self.vision_maps = _MapEncoder(config, init_weights, f"{config.backbone} rotation net")
        self.tactile_maps = _MapEncoder(config, init_weights, f"{config.backbone} rotation net")
        self.initialisation = self.vision_maps.initialisation
        self.log_scale = nn.Parameter(torch.tensor(math.log(10.0)))
        self._views = AugmentConfig()  # only its field of view: turns are about the centre

    def _disc(self, x: torch.Tensor) -> torch.Tensor:
        size = x.shape[-1]
        r = (torch.arange(size, device=x.device, dtype=x.dtype) - (size - 1) / 2) / (size / 2)
        return ((r[None, :] ** 2 + r[:, None] ** 2) <= 1.0).to(x.dtype)

    def forward(self, vision: torch.Tensor, tactile: torch.Tensor) -> torch.Tensor:
        batch, bins = tactile.shape[0], self.n_bins
        disc = self._disc(vision)
        v = self.vision_maps(vision.expand(-1, 3, -1, -1) * disc)
        back = -torch.arange(bins, device=tactile.device, dtype=tactile.dtype) * (360.0 / bins)
        turned = turn_views(tactile.repeat_interleave(bins, 0), back.repeat(batch), self._views)
        t = self.tactile_maps(turned * disc).view(batch, bins, -1)
        scores = torch.einsum("bd,bkd->bk", v, t)
        return scores * self.log_scale.clamp(max=math.log(100.0)).exp()


RotationNetwork = StackedRotationNet | TurnScanRotationNet


def build_rotation_net(config: RotationConfig, init_weights: bool = True) -> RotationNetwork:
    if config.kind == "turn_scan":
        return TurnScanRotationNet(config, init_weights)
    return StackedRotationNet(config, init_weights)


@dataclass(frozen=True)
class RotationPrediction:
    probs: torch.Tensor  # (B, N_b), rows sum to 1
    confidence: torch.Tensor  # (B,) variance of each row's probabilities
    angle: torch.Tensor  # (B,) radians in [0, 2pi)
    best_bin: torch.Tensor  # (B,) int64


def confidence(probs: torch.Tensor) -> torch.Tensor:
    """Variance of the distribution's values over the bins (population variance)."""
    return probs.var(dim=-1, unbiased=False)


def direction(probs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Angle estimate and best bin: the best bin's centre moved towards the heavier neighbour.

    angle = c_b + w * (p_{b+1} - p_{b-1}) / (p_{b-1} + p_b + p_{b+1}), the weighted mean of the
    three centres written relative to c_b so that it is correct across the 0 / 2pi wrap.
    """
    n_bins = probs.shape[-1]
    best = probs.argmax(dim=-1)
    p_best = probs.gather(-1, best[:, None])[:, 0]
    p_next = probs.gather(-1, ((best + 1) % n_bins)[:, None])[:, 0]
    p_prev = probs.gather(-1, ((best - 1) % n_bins)[:, None])[:, 0]
    width = bin_width(n_bins)
    total = (p_prev + p_best + p_next).clamp_min(1e-12)
    angle = best.to(probs.dtype) * width + width * (p_next - p_prev) / total
    return torch.remainder(angle, 2 * math.pi), best


def fold_half_turn_logits(logits: torch.Tensor) -> torch.Tensor:
    """(B, N_b) logits -> (B, N_b / 2) logits of the distribution folded onto the half circle:
    folded bin j is bins j and j + N_b / 2 together (their log-sum-exp), so its softmax is the
    sum of the two probabilities. N_b must be even."""
    half = logits.shape[-1] // 2
    return torch.logsumexp(torch.stack([logits[..., :half], logits[..., half:]]), dim=0)


def rotation_loss(logits: torch.Tensor, labels: torch.Tensor, period_deg: int) -> torch.Tensor:
    """Cross-entropy of the relative-rotation bin; with ``period_deg = 180`` on the folded
    distribution against the label modulo a half turn."""
    logits = logits.float()
    if period_deg == 180:
        half = logits.shape[-1] // 2
        return nn.functional.cross_entropy(fold_half_turn_logits(logits), labels % half)
    return nn.functional.cross_entropy(logits, labels)


def predicted_bins(
    logits: torch.Tensor, labels: torch.Tensor, period_deg: int
) -> tuple[torch.Tensor, torch.Tensor, int]:
    """(predicted bin, true bin, number of bins) on the network's own circle: the full turn,
    or for ``period_deg = 180`` the half turn (folded argmax, labels modulo N_b / 2)."""
    if period_deg == 180:
        half = logits.shape[-1] // 2
        return fold_half_turn_logits(logits.float()).argmax(dim=-1), labels % half, half
    return logits.argmax(dim=-1), labels, logits.shape[-1]


def predict_from_logits(logits: torch.Tensor) -> RotationPrediction:
    return predict_from_probs(torch.softmax(logits.float(), dim=-1))


def predict_from_probs(probs: torch.Tensor) -> RotationPrediction:
    if probs.dim() == 1:
        probs = probs[None]
    angle, best = direction(probs)
    return RotationPrediction(probs=probs, confidence=confidence(probs), angle=angle, best_bin=best)


@torch.no_grad()
def predict(
    net: RotationNetwork, vision: torch.Tensor, tactile: torch.Tensor
) -> RotationPrediction:
    was_training = net.training
    net.eval()
    try:
        return predict_from_logits(net(vision, tactile))
    finally:
        net.train(was_training)
