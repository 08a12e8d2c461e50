"""Many vision views through a checkpoint's vision encoder at once, as fast as the CPU allows.

The passive tasks embed thousands of views per query (10 000 patches for a whole-workspace
localisation map, 1 200 augmented canonical images for the classifier). They go through the
network in chunks (so the float batch never holds all of them) and through an inference copy of
the encoder with batch norm folded into the convolutions and the grayscale-to-3-channel
replication folded into the first convolution's weights: the same function, about twice as
fast on the CPU for both the tiny backbone and RegNetY-800MF (ops/bench/bench_localize.py).
The copy is checked against the checkpoint's network on a probe batch when it is built and is
not used if they differ; any network it cannot fold runs as it is.
"""

from __future__ import annotations

import copy
import itertools
import weakref

import numpy as np
import numpy.typing as npt
import torch
import torch.nn.functional as F  # noqa: N812  (torch's conventional alias)
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

from tasks.perception import Perception
from training.models import Encoder

U8 = npt.NDArray[np.uint8]
F32 = npt.NDArray[np.float32]

EMBED_CHUNK = 512
PROBE_TOLERANCE = 1e-4

_FAST: weakref.WeakKeyDictionary[nn.Module, nn.Module | None] = weakref.WeakKeyDictionary()


def _fuse_conv_bn(module: nn.Module) -> None:
    """Fold every BatchNorm2d that directly follows a Conv2d in a Sequential into the conv."""
    for child in module.children():
        _fuse_conv_bn(child)
    if isinstance(module, nn.Sequential):
        names = list(module._modules)
        for a, b in itertools.pairwise(names):
            conv, norm = module._modules[a], module._modules[b]
            if isinstance(conv, nn.Conv2d) and isinstance(norm, nn.BatchNorm2d):
                module._modules[a] = fuse_conv_bn_eval(conv, norm)
                module._modules[b] = nn.Identity()


class _GrayEncoder(nn.Module):
    """The vision encoder for inference: (B, 1, S, S) in, unit vectors out.

    Replicating one channel to three and convolving equals convolving the one channel with the
    three input-channel weights summed, at a third of the first layer's cost.
    """

    def __init__(self, encoder: Encoder) -> None:
        super().__init__()
        backbone = copy.deepcopy(encoder.backbone).eval()
        _fuse_conv_bn(backbone)
        first = next(m for m in backbone.modules() if isinstance(m, nn.Conv2d))
        if first.in_channels != 3 or first.groups != 1:
            raise ValueError("first convolution is not a 3-channel stem")
        first.weight = nn.Parameter(first.weight.detach().sum(1, keepdim=True))
        first.in_channels = 1
        self.backbone = backbone.to(memory_format=torch.channels_last)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.backbone(x.contiguous(memory_format=torch.channels_last))
        return F.normalize(out, dim=-1)


def fast_vision_encoder(perception: Perception) -> nn.Module | None:
    """The folded copy of this checkpoint's vision encoder, or None where it does not match."""
    net = perception.checkpoint.vision
    if net in _FAST:
        return _FAST[net]
    fast: nn.Module | None = None
    if isinstance(net, Encoder) and net.modality == "vision":
        try:
            candidate = _GrayEncoder(net).to(perception.device).eval()
        except (ValueError, StopIteration):
            candidate = None
        if candidate is not None and same_on_probe(candidate, net, perception, 4, 0):
            fast = candidate
    _FAST[net] = fast
    return fast


def same_on_probe(
    candidate: nn.Module, net: nn.Module, perception: Perception, n: int, seed: int
) -> bool:
    """Whether an inference copy gives the network's embeddings on ``n`` random views."""
    size = perception.config.size
    probe = torch.rand(n, 1, size, size, generator=torch.Generator().manual_seed(seed))
    probe = probe.to(perception.device)
    with torch.inference_mode():
        diff = (candidate(probe) - net(probe)).abs().max().item()
    return bool(diff < PROBE_TOLERANCE)


def embed_vision_fast(perception: Perception, views: U8) -> F32:
    """(N, d) embeddings of N vision views, as :meth:`Perception.embed_vision_views` computes
    them (to float rounding), in chunks so the float batch never holds all N at once."""
    fast = fast_vision_encoder(perception)
    if fast is None:
        chunks = [
            perception.embed_vision_views(list(views[i : i + EMBED_CHUNK]))
            for i in range(0, len(views), EMBED_CHUNK)
        ]
    else:
        chunks = []
        with torch.inference_mode():
            for i in range(0, len(views), EMBED_CHUNK):
                batch = torch.from_numpy(np.ascontiguousarray(views[i : i + EMBED_CHUNK]))
                x = batch.unsqueeze(1).to(perception.device).float().div_(255.0)
                chunks.append(fast(x).float().cpu().numpy())
    if not chunks:
        return np.zeros((0, perception.embed_dim), np.float32)
    return np.concatenate(chunks).astype(np.float32)
