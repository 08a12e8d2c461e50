"""Vision and tactile encoders: a torchvision backbone whose final layer maps to d, L2-normalised.

Backbones keep torchvision's module names (``fc`` is the replaced layer), so an ImageNet state
dict from torchvision loads by name. ``tiny`` is a four-layer CNN for tests and quick runs: it
trains in seconds on a CPU, where RegNetY-400MF already takes minutes. ``resnet10_narrow`` is
what one CPU can train to a useful encoder in an hour (BENCHMARKS.md "Training quality"):
torchvision's ResNet basic blocks, one per stage, 16-32-64-128 channels, a 3 x 3 stride-2 stem
in place of ImageNet's 7 x 7 and max pool (the inputs are 96-128 px, not 224), no ImageNet
weights.
"""

from __future__ import annotations

import itertools
import sys
from collections.abc import Callable
from typing import cast

import torch
import torch.nn.functional as F  # noqa: N812
import torchvision
from torch import nn

from schemas.errors import SsvtpError
from schemas.training import BackboneName, EncoderConfig, Initialisation
from training.pretrained import WeightsError, resolve

# name -> (constructor, width of the features entering the final layer)
TORCHVISION_BACKBONES: dict[str, tuple[Callable[[], nn.Module], int]] = {
    "regnet_y_800mf": (lambda: torchvision.models.regnet_y_800mf(weights=None), 784),
    "regnet_y_400mf": (lambda: torchvision.models.regnet_y_400mf(weights=None), 440),
    "regnet_y_1_6gf": (lambda: torchvision.models.regnet_y_1_6gf(weights=None), 888),
    "resnet18": (lambda: torchvision.models.resnet18(weights=None), 512),
}
BACKBONES: tuple[str, ...] = (*TORCHVISION_BACKBONES, "resnet10_narrow", "tiny")

_noticed: set[str] = set()


class TinyNet(nn.Module):
    """A small CNN with torchvision's interface: ``fc`` after global pooling."""

    def __init__(self, width: int = 32) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        channels = [3, width // 2, width, width, 2 * width]
        for c_in, c_out in itertools.pairwise(channels):
            layers += [nn.Conv2d(c_in, c_out, 3, 2, 1, bias=False), nn.BatchNorm2d(c_out)]
            layers.append(nn.ReLU(inplace=True))
        self.features = nn.Sequential(*layers)
        self.pool = nn.AdaptiveAvgPool2d(1)
        self.fc: nn.Module = nn.Linear(2 * width, 1000)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return cast(torch.Tensor, self.fc(torch.flatten(self.pool(self.features(x)), 1)))


TINY_FEATURES = 64


class NarrowResNet(nn.Module):
    """ResNet-10 (one basic block a stage) at a quarter of ResNet's width, for small inputs."""

    def __init__(self, width: int = 16) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(3, width, 3, 2, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(width)
        self.relu = nn.ReLU(inplace=True)
        stages: list[nn.Module] = []
        c_in = width
        for i in range(4):
            c_out, stride = width * 2**i, 1 if i == 0 else 2
            downsample = None
            if stride != 1 or c_in != c_out:
                downsample = nn.Sequential(
                    torchvision.models.resnet.conv1x1(c_in, c_out, stride), nn.BatchNorm2d(c_out)
                )
            stages.append(torchvision.models.resnet.BasicBlock(c_in, c_out, stride, downsample))
            c_in = c_out
        self.layer1, self.layer2, self.layer3, self.layer4 = stages
        self.avgpool = nn.AdaptiveAvgPool2d(1)
        self.fc: nn.Module = nn.Linear(c_in, 1000)
        self.features_out = c_in

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.relu(self.bn1(self.conv1(x)))
        x = self.layer4(self.layer3(self.layer2(self.layer1(x))))
        return cast(torch.Tensor, self.fc(torch.flatten(self.avgpool(x), 1)))


def build_backbone(name: BackboneName | str) -> tuple[nn.Module, int]:
    """A freshly initialised backbone (classifier still in place) and its feature width."""
    if name == "tiny":
        return TinyNet(), TINY_FEATURES
    if name == "resnet10_narrow":
        net = NarrowResNet()
        return net, net.features_out
    if name not in TORCHVISION_BACKBONES:
        raise SsvtpError(f"unknown backbone {name!r}; choose one of {', '.join(BACKBONES)}")
    make, features = TORCHVISION_BACKBONES[name]
    return make(), features


def trunk_and_head(backbone: nn.Module) -> tuple[nn.Sequential, nn.Linear] | None:
    """(convolutional trunk, final linear layer) of a backbone whose children run in order and
    end in global average pooling and ``fc`` (torchvision's RegNets and ResNets, the tiny net);
    None for any other layout. The trunk shares the backbone's modules (and weights)."""
    children = list(backbone.named_children())
    names = [name for name, _ in children]
    pools = [i for i, (_, m) in enumerate(children) if isinstance(m, nn.AdaptiveAvgPool2d)]
    if len(pools) != 1 or names[-1] != "fc" or pools[0] != len(children) - 2:
        return None
    head = children[-1][1]
    if not isinstance(head, nn.Linear):
        return None
    return nn.Sequential(*[m for _, m in children[: pools[0]]]), head


def load_pretrained(
    module: nn.Module, pretrained: str | None, backbone: str, what: str
) -> Initialisation:
    """Load the configured starting weights (:mod:`training.pretrained`) into ``module`` by
    name, skipping layers this project replaces; how it started, for the manifest.

    Layers whose shape differs (the final ``fc``, a 6-channel stem) are left as initialised
    (the stem is handled by the caller before); every other backbone weight must be present.
    """
    weights, record = resolve(pretrained, backbone)
    if weights is None:
        if pretrained is None and what not in _noticed:
            _noticed.add(what)
            print(
                f"ssvtp: notice: the {what} starts from random weights (pretrained is not set; "
                "'imagenet' starts from ImageNet weights, as the paper did)",
                file=sys.stderr,
                flush=True,
            )
        return record
    own = module.state_dict()
    usable = {k: v for k, v in weights.items() if k in own and own[k].shape == v.shape}
    missing = [k for k in own if k not in usable and not k.startswith("fc.")]
    if missing:
        raise WeightsError(
            f"{record.file} does not fit the {what}: {len(missing)} tensors missing or of another "
            f"shape (first: {missing[0]})"
        )
    module.load_state_dict(usable, strict=False)
    return record


class Encoder(nn.Module):
    """f(x) = normalize(W backbone(x)); vision input is grayscale (B, 1, S, S)."""

    def __init__(self, config: EncoderConfig, modality: str, init_weights: bool = True) -> None:
        """``init_weights=False`` skips the pretrained weights (and their notice): for a network
        about to receive a checkpoint's weights."""
        super().__init__()
        if modality not in ("vision", "tactile"):
            raise ValueError(f"modality must be 'vision' or 'tactile', not {modality!r}")
        self.modality = modality
        self.backbone, features = build_backbone(config.backbone)
        # where the weights started, for the checkpoint manifest (None: a checkpoint's follow)
        self.initialisation: Initialisation | None = None
        if init_weights:
            self.initialisation = load_pretrained(
                self.backbone, config.pretrained, config.backbone, f"{config.backbone} encoder"
            )
        self.backbone.fc = nn.Linear(features, config.embed_dim)
        self.feature_width = features

    def forward(
        self,
        x: torch.Tensor,
        more: torch.Tensor | None = None,
        pooled: bool = False,
        maps: bool = False,
    ) -> torch.Tensor | tuple[torch.Tensor, ...]:
        """Unit embeddings (B, d) of ``x``; with ``more`` (views of another size: a second
        tactile view) theirs appended, (B + B', d): one forward call, as DDP wants it. With
        ``pooled`` also the trunk's pooled features the final layer maps to d, (B [+ B'], F);
        with ``maps`` last the trunk's feature map of ``x`` before pooling, (B, F, h, w), for a
        dense loss term (the embeddings are the same either way: one trunk pass)."""
        views = [x] if more is None else [x, more]
        if not pooled and not maps:
            embedded = [self.backbone(self._channels(view)) for view in views]
            return F.normalize(torch.cat(embedded), dim=-1)
        trunk, head = self.trunk_and_head()
        grids = [trunk(self._channels(v)) for v in views]
        features = torch.flatten(torch.cat([F.adaptive_avg_pool2d(g, 1) for g in grids]), 1)
        out: tuple[torch.Tensor, ...] = (F.normalize(head(features), dim=-1),)
        if pooled:
            out = (*out, features)
        if maps:
            out = (*out, grids[0])
        return out

    def trunk_and_head(self) -> tuple[nn.Sequential, nn.Linear]:
        """The backbone's trunk (up to its global pooling) and final layer, sharing weights."""
        parts = trunk_and_head(self.backbone)
        if parts is None:
            raise SsvtpError(
                f"the {type(self.backbone).__name__} backbone does not end in global pooling "
                "and a final linear layer, so its pooled features cannot be taken"
            )
        return parts

    def _channels(self, x: torch.Tensor) -> torch.Tensor:
        if self.modality == "vision":
            # grayscale replicated to the 3 channels the backbone (and ImageNet) expects
            return x.expand(-1, 3, -1, -1)
        return x


def build_encoders(config: EncoderConfig, init_weights: bool = True) -> tuple[Encoder, Encoder]:
    return Encoder(config, "vision", init_weights), Encoder(config, "tactile", init_weights)
