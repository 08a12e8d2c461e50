"""Vision and tactile encoders: a torchvision backbone whose final layer maps to d, L2-normalised.

Backbones keep torchvision's module names (``fc`` is the replaced layer), so an ImageNet state
dict from torchvision loads by name. ``tiny`` is a four-layer CNN for tests and quick runs: it
trains in seconds on a CPU, where RegNetY-400MF already takes minutes.
"""

from __future__ import annotations

import itertools
import sys
from collections.abc import Callable
from pathlib import Path
from typing import cast

import torch
import torch.nn.functional as F  # noqa: N812
import torchvision
from torch import nn

from schemas.errors import SsvtpError
from schemas.training import BackboneName, EncoderConfig
from training.checkpoint_io import load_tensors

# name -> (constructor, width of the features entering the final layer)
TORCHVISION_BACKBONES: dict[str, tuple[Callable[[], nn.Module], int]] = {
    "regnet_y_800mf": (lambda: torchvision.models.regnet_y_800mf(weights=None), 784),
    "regnet_y_400mf": (lambda: torchvision.models.regnet_y_400mf(weights=None), 440),
    "regnet_y_1_6gf": (lambda: torchvision.models.regnet_y_1_6gf(weights=None), 888),
    "resnet18": (lambda: torchvision.models.resnet18(weights=None), 512),
}
BACKBONES: tuple[str, ...] = (*TORCHVISION_BACKBONES, "tiny")

_noticed: set[str] = set()


class WeightsError(SsvtpError):
    """A pretrained-weights file is missing, unreadable or does not fit the backbone."""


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


def build_backbone(name: BackboneName | str) -> tuple[nn.Module, int]:
    """A freshly initialised backbone (classifier still in place) and its feature width."""
    if name == "tiny":
        return TinyNet(), TINY_FEATURES
    if name not in TORCHVISION_BACKBONES:
        raise SsvtpError(f"unknown backbone {name!r}; choose one of {', '.join(BACKBONES)}")
    make, features = TORCHVISION_BACKBONES[name]
    return make(), features


def read_weights_file(path: Path) -> dict[str, torch.Tensor]:
    """Tensors from a local weights file without executing code: safetensors, or a torch file
    through ``torch.load(weights_only=True)``, which refuses anything but tensors and plain data.
    """
    if not path.is_file():
        raise WeightsError(f"pretrained weights file {path} does not exist")
    try:
        if path.suffix == ".safetensors":
            return load_tensors(path)
        loaded = torch.load(path, map_location="cpu", weights_only=True)
    except SsvtpError:
        raise
    except Exception as err:  # torch raises UnpicklingError, RuntimeError, ... for bad files
        raise WeightsError(f"cannot read pretrained weights {path}: {err}") from None
    if isinstance(loaded, dict) and "state_dict" in loaded:
        loaded = loaded["state_dict"]
    if not isinstance(loaded, dict) or not all(
        isinstance(v, torch.Tensor) for v in loaded.values()
    ):
        raise WeightsError(f"{path} is not a state dict of tensors")
    return {str(k): v for k, v in loaded.items()}


def load_pretrained(module: nn.Module, path: Path | None, what: str) -> None:
    """Load ImageNet weights into ``module`` by name, skipping layers this project replaces.

    Layers whose shape differs (the final ``fc``, a 6-channel stem) are left as initialised
    (the stem is handled by the caller before); every other backbone weight must be present.
    """
    if path is None:
        if what not in _noticed:
            _noticed.add(what)
            print(
                f"ssvtp: notice: the {what} starts from random weights (no pretrained_weights "
                "file configured); the paper started from ImageNet weights",
                file=sys.stderr,
                flush=True,
            )
        return
    weights = read_weights_file(path)
    own = module.state_dict()
    usable = {k: v for k, v in weights.items() if k in own and own[k].shape == v.shape}
    missing = [k for k in own if k not in usable and not k.startswith("fc.")]
    if missing:
        raise WeightsError(
            f"{path} does not fit the {what}: {len(missing)} tensors missing or of another shape "
            f"(first: {missing[0]})"
        )
    module.load_state_dict(usable, strict=False)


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
        if init_weights:
            load_pretrained(self.backbone, config.pretrained_weights, f"{config.backbone} encoder")
        self.backbone.fc = nn.Linear(features, config.embed_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.modality == "vision":
            # grayscale replicated to the 3 channels the backbone (and ImageNet) expects
            x = x.expand(-1, 3, -1, -1)
        return F.normalize(self.backbone(x), dim=-1)


def build_encoders(config: EncoderConfig, init_weights: bool = True) -> tuple[Encoder, Encoder]:
    return Encoder(config, "vision", init_weights), Encoder(config, "tactile", init_weights)
