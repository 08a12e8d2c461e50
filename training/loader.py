"""Load a published checkpoint into networks: by version or ``latest``, from a directory or URL.

What task runners call. Every file is verified against the manifest (in :func:`fetch`, and again
here for a directory given directly) and read as safetensors only: loading never unpickles.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import cast

import torch

from schemas.training import CheckpointManifest
from training.checkpoint_io import load_tensors
from training.checkpoint_spec import ROTATION, build_network, check_network_files
from training.models import Encoder
from training.registry import LATEST, MANIFEST, fetch, parse_manifest, verify_directory
from training.rotation import RotationNetwork


@dataclass
class LoadedCheckpoint:
    manifest: CheckpointManifest
    path: Path
    vision: Encoder
    tactile: Encoder
    rotation: RotationNetwork | None


def load_checkpoint_dir(directory: Path) -> LoadedCheckpoint:
    """Networks of a checkpoint directory (a fetched one, or a version in a registry)."""
    manifest = parse_manifest((directory / MANIFEST).read_bytes(), str(directory))
    verify_directory(directory, manifest)
    # every file holds exactly the tensors its network is built with, so loading cannot fail
    check_network_files(directory, manifest, f"checkpoint {manifest.version}")
    networks: dict[str, torch.nn.Module] = {}
    for network, file_name in manifest.networks.items():
        networks[network] = build_network(manifest.model, network)
        networks[network].load_state_dict(load_tensors(directory / file_name))
        networks[network].eval()
    rotation = networks.get(ROTATION)
    return LoadedCheckpoint(
        manifest,
        directory,
        cast(Encoder, networks["vision"]),
        cast(Encoder, networks["tactile"]),
        cast(RotationNetwork, rotation) if rotation is not None else None,
    )


def load_checkpoint(
    registry: str | Path, version: str = LATEST, cache_dir: Path | None = None
) -> LoadedCheckpoint:
    """Fetch (verified, cached) and load ``version`` of ``registry``."""
    fetched = fetch(registry, version, cache_dir)
    return load_checkpoint_dir(fetched.path)
