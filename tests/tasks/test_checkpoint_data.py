"""A checkpoint's own split of its dataset: real shards from the sim collector, a tiny checkpoint
whose manifest names that dataset version (or another, or none)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from dataset.versions import create_version
from schemas.training import CheckpointManifest
from tasks.checkpoint_data import checkpoint_split
from tasks.errors import TaskError
from tests.sim_data import collect_sim_shards
from tests.training.conftest import draft_fields, tiny_networks
from training.loader import load_checkpoint_dir
from training.registry import Registry


@pytest.fixture(scope="module")
def trained_on(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, CheckpointManifest]:
    """Two rounds of 16 pairs, round 1 held out, and a checkpoint manifest naming the version."""
    root = tmp_path_factory.mktemp("split")
    data = collect_sim_shards(root / "data", 32, per_shard=8)
    dataset, _ = create_version(data, test_rounds=[1])
    fields = replace(draft_fields(), dataset={"version": dataset.id, "shards": []})
    Registry(root / "reg").publish(tiny_networks(), fields)
    return data, load_checkpoint_dir(root / "reg" / "v0001").manifest


def test_each_split_is_its_own_rounds_pairs(trained_on: tuple[Path, CheckpointManifest]) -> None:
    data, manifest = trained_on
    held_out = checkpoint_split(manifest, data, "test")
    training = checkpoint_split(manifest, data, "train")
    assert held_out.dataset.id == manifest.dataset.version
    assert {held_out.reader.refs[i].round for i in held_out.indices} == {1}
    assert {training.reader.refs[i].round for i in training.indices} == {0}
    assert len(held_out.indices) + len(training.indices) == 32
    assert held_out.indices == sorted(held_out.indices)


@pytest.mark.parametrize(
    ("dataset", "minimum", "message"),
    [
        ({"version": None}, 2, "names no dataset version"),
        ({"version": "0123456789abcdef"}, 2, "dataset version 0123456789abcdef of checkpoint"),
        ({}, 17, "holds 16 held-out pairs; need >= 17"),
    ],
)
def test_what_a_user_can_get_wrong_is_one_line(
    trained_on: tuple[Path, CheckpointManifest],
    dataset: dict[str, str | None],
    minimum: int,
    message: str,
) -> None:
    data, manifest = trained_on
    named = manifest.model_copy(update={"dataset": manifest.dataset.model_copy(update=dataset)})
    with pytest.raises(TaskError, match=message):
        checkpoint_split(named, data, "test", minimum)
