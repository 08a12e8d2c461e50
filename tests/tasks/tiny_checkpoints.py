"""Random tiny checkpoints for the task tests: one with a rotation network, one without."""

from __future__ import annotations

from pathlib import Path

from schemas.training import CheckpointManifest
from tests.training.conftest import draft_fields, publish_tiny, tiny_config, tiny_networks
from training.registry import DraftFields, Registry
from training.trainer import model_spec

__all__ = ["publish_tiny", "publish_tiny_without_rotation"]


def publish_tiny_without_rotation(root: Path) -> CheckpointManifest:
    """Encoders only: a checkpoint edge following must refuse."""
    networks = tiny_networks()
    del networks["rotation"]
    fields = draft_fields()
    spec = model_spec(tiny_config(), with_rotation=False).model_dump()
    no_rotation = DraftFields(
        run_id=fields.run_id,
        model=spec,
        dataset=fields.dataset,
        training_config=fields.training_config,
        metrics=fields.metrics,
        code_version=fields.code_version,
    )
    return Registry(root).publish(networks, no_rotation)
