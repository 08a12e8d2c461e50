"""Where a backbone's starting weights come from: ImageNet by name, a local file, or nothing.

``pretrained = "imagenet"`` takes torchvision's default ImageNet weights for the backbone (its
weight enum, e.g. ``RegNet_Y_800MF_Weights.IMAGENET1K_V2``) from torch's own cache,
``torch.hub.get_dir()/checkpoints/<file>`` (``TORCH_HOME``, default ``~/.cache/torch/hub``), the
file name torchvision itself uses, so weights any torchvision program fetched are found. A
cached file is used without touching the network; a missing one is downloaded once (its hash
prefix checked, as torch does); with neither, :class:`WeightsError` says in one line where to
put the file. Nothing falls back to random weights behind the user's back.

Any other value is a path to a local weights file; ``"random"`` (or nothing, with a notice)
starts from scratch. Each choice is described by a :class:`schemas.training.Initialisation`
that the checkpoint manifest keeps (name, file and its sha256).
"""

from __future__ import annotations

import hashlib
import os
import sys
from collections.abc import Collection
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import torch
import torchvision

from schemas.errors import SsvtpError
from schemas.training import Initialisation, TrainingConfig
from training.checkpoint_io import load_tensors

IMAGENET = "imagenet"
RANDOM = "random"


class WeightsError(SsvtpError):
    """A pretrained-weights file is missing, unreadable or does not fit the backbone."""


def imagenet_weights(backbone: str) -> Any:
    """torchvision's default ImageNet weights (an enum member) of ``backbone``."""
    try:
        return torchvision.models.get_model_weights(backbone).DEFAULT
    except ValueError:
        raise WeightsError(
            f"the {backbone} backbone has no ImageNet weights in torchvision; use a torchvision "
            "backbone, or pretrained = a local weights file"
        ) from None


def torch_cache_file(url: str) -> Path:
    """Where ``torch.hub.load_state_dict_from_url`` keeps the file of ``url``."""
    return Path(torch.hub.get_dir()) / "checkpoints" / os.path.basename(urlsplit(url).path)


def imagenet_file(backbone: str, download: bool = True) -> tuple[Path, str]:
    """(the cached weights file, torchvision's name of the weights), downloading if needed."""
    weights = imagenet_weights(backbone)
    name = f"{type(weights).__name__}.{weights.name}"
    path = torch_cache_file(weights.url)
    if path.is_file():
        return path, name
    reason = "downloading is off"
    if download:
        path.parent.mkdir(parents=True, exist_ok=True)
        match = torch.hub.HASH_REGEX.search(path.name)
        try:
            torch.hub.download_url_to_file(
                weights.url,
                str(path),
                hash_prefix=match.group(1) if match else None,
                progress=sys.stderr.isatty(),
            )
            return path, name
        except (OSError, RuntimeError, ValueError) as err:  # URLError is an OSError
            reason = str(getattr(err, "reason", err)).splitlines()[0]
    raise WeightsError(
        f"the ImageNet weights {name} are not in the torch cache ({path}) and could not be "
        f"downloaded ({reason}): fetch {weights.url} on a machine with network and copy it "
        "there (TORCH_HOME moves the cache), or set pretrained to a local weights file"
    )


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


def _sha256(path: Path) -> str:
    with path.open("rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def resolve(
    pretrained: str | None, backbone: str
) -> tuple[dict[str, torch.Tensor] | None, Initialisation]:
    """The weights to start ``backbone`` from (None: random) and how to record that."""
    if pretrained is None or pretrained == RANDOM:
        return None, Initialisation(source="random")
    if pretrained == IMAGENET:
        path, name = imagenet_file(backbone)
        record = Initialisation(source="imagenet", name=name, file=path.name, sha256=_sha256(path))
        return read_weights_file(path), record
    path = Path(pretrained).expanduser()
    tensors = read_weights_file(path)
    return tensors, Initialisation(source="file", file=str(path), sha256=_sha256(path))


def prepare(config: TrainingConfig, seeded: Collection[str] = ()) -> None:
    """Fetch whatever ImageNet weights ``config`` names now, before any data is read: a
    missing file fails the command at once, not after the dataset is built. Networks in
    ``seeded`` start from a parent's weights and need none."""
    wanted = []
    if not {"vision", "tactile"} <= set(seeded):
        wanted.append((config.encoder.pretrained, config.encoder.backbone))
    if config.rotation.reads_start_weights(from_parent="rotation" in seeded):
        wanted.append((config.rotation.pretrained, config.rotation.backbone))
    for pretrained, backbone in wanted:
        if pretrained == IMAGENET:
            imagenet_file(backbone)
        elif pretrained not in (None, RANDOM) and not Path(pretrained).expanduser().is_file():
            raise WeightsError(f"pretrained weights file {pretrained} does not exist")
