"""Checkpoints for the benchmarks and probes, published into a local registry and loaded the way
task runners load one (fetch, verify, build, load): random weights for the task benchmarks
(weights do not change speed), or a training run's weights for the probes."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import torch

from schemas.training import TrainingConfig
from tasks.perception import Perception
from training.models import build_encoders
from training.registry import DraftFields, Registry
from training.rotation import build_rotation_net
from training.trainer import model_spec


def published_perception(
    root: Path,
    name: str,
    config: TrainingConfig,
    networks: Mapping[str, Mapping[str, torch.Tensor]],
) -> Perception:
    """``networks`` (state dicts by network name) of ``config``'s model, published under
    ``root/registry-NAME`` and loaded back."""
    fields = DraftFields(
        run_id=name,
        model=model_spec(config, with_rotation="rotation" in networks).model_dump(),
        dataset={"version": "bench", "shards": [{"path": "r001.mcap", "sha256": "0" * 64}]},
        training_config=config.model_dump(mode="json"),
        metrics={},
        code_version="bench",
    )
    registry = root / f"registry-{name}"
    Registry(registry).publish(networks, fields)
    return Perception.from_registry(registry, "latest", root / f"cache-{name}")


def random_perception(root: Path, backbone: str, size: int, with_rotation: bool) -> Perception:
    """Networks of ``backbone`` at ``size`` (and the rotation net), published and loaded."""
    config = TrainingConfig.model_validate(
        {"encoder": {"backbone": backbone, "input_size": size}, "rotation": {"backbone": backbone}}
    )
    torch.manual_seed(0)
    vision, tactile = build_encoders(config.encoder)
    networks = {"vision": vision.state_dict(), "tactile": tactile.state_dict()}
    if with_rotation:
        networks["rotation"] = build_rotation_net(config.rotation).state_dict()
    return published_perception(root, f"bench-{backbone}-{size}", config, networks)
