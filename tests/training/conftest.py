"""Tiny networks and registries for the training tests: everything trains or loads in seconds."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import pytest
import torch

from schemas.training import CheckpointManifest, TrainingConfig
from training.models import build_encoders
from training.registry import DraftFields, Registry
from training.rotation import build_rotation_net
from training.trainer import model_spec

REPO = Path(__file__).resolve().parents[2]
SIZE = 32


def tiny_config(**sections: dict[str, Any]) -> TrainingConfig:
    """The small backbone at 32 x 32, batch 64, lr 3e-3, no progress bars."""
    data: dict[str, Any] = {
        "encoder": {"backbone": "tiny", "input_size": SIZE},
        "optim": {"lr": 3e-3, "epochs": 3, "batch_size": 64},
        "rotation": {"backbone": "tiny", "optim": {"lr": 3e-3, "epochs": 1, "batch_size": 32}},
        "validation": {"candidates": 32},
        "run": {"progress": False, "log_every_steps": 1},
    }
    for name, values in sections.items():
        data[name] = {**data.get(name, {}), **values}
    return TrainingConfig.model_validate(data)


def tiny_toml_text(batch_size: int = 16, candidates: int = 16, epochs: int = 2) -> str:
    """A ``--config`` file for ``ssvtp train``: the small backbone at 32 x 32, no progress."""
    return f"""
[training.encoder]
backbone = "tiny"
input_size = 32
[training.optim]
lr = 0.003
epochs = {epochs}
batch_size = {batch_size}
[training.rotation]
backbone = "tiny"
[training.rotation.optim]
lr = 0.003
epochs = 1
batch_size = {batch_size}
[training.validation]
candidates = {candidates}
[training.run]
progress = false
threads = 1
"""


def tiny_networks(seed: int = 0) -> dict[str, dict[str, torch.Tensor]]:
    config = tiny_config()
    torch.manual_seed(seed)
    vision, tactile = build_encoders(config.encoder)
    rotation = build_rotation_net(config.rotation)
    return {
        "vision": vision.state_dict(),
        "tactile": tactile.state_dict(),
        "rotation": rotation.state_dict(),
    }


def draft_fields(run_id: str = "run-a", **extra: Any) -> DraftFields:
    config = tiny_config()
    return DraftFields(
        run_id=run_id,
        model=model_spec(config, with_rotation=True).model_dump(),
        dataset={"version": "ds-test", "shards": [{"path": "r001.mcap", "sha256": "0" * 64}]},
        training_config=config.model_dump(mode="json"),
        metrics={"v2t_top1": 0.5},
        code_version="test",
        **extra,
    )


def publish_tiny(root: Path, run_id: str = "run-a", seed: int = 0) -> CheckpointManifest:
    return Registry(root).publish(tiny_networks(seed), draft_fields(run_id))


def subprocess_env() -> dict[str, str]:
    """The environment for a child Python: this source tree importable, one thread each."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env["OMP_NUM_THREADS"] = "1"
    return env


@pytest.fixture(autouse=True, scope="session")
def one_thread() -> None:
    """One intra-op thread: on 2 shared cores, two OpenMP threads run tiny convolutions about
    ten times slower than one (measured here) because they spin waiting for each other."""
    torch.set_num_threads(1)


@pytest.fixture
def registry_dir(tmp_path: Path) -> Path:
    return tmp_path / "registry"
