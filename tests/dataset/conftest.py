"""Session fixtures: one real data directory collected on the sim rig (40 pairs, 3 rounds,
10 pairs a shard) and a version of it. Tests that change files work on copies."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from dataset.manifest import Manifest
from dataset.versions import DatasetStore, create_version
from tests.sim_data import collect_sim_shards

PAIRS = 40


def collect(data_dir: Path, pairs: int = PAIRS, per_shard: int = 10) -> Path:
    return collect_sim_shards(data_dir, pairs, per_shard)


@pytest.fixture(scope="session")
def collected(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Read-only: never write into it (copy it with ``data_copy``)."""
    data_dir = collect(tmp_path_factory.mktemp("collected") / "data")
    create_version(data_dir, test_rounds=[2])
    return data_dir


@pytest.fixture(scope="session")
def version(collected: Path) -> Manifest:
    return DatasetStore(collected).latest()


@pytest.fixture
def data_copy(collected: Path, tmp_path: Path) -> Path:
    target = tmp_path / "data"
    shutil.copytree(collected, target, ignore=shutil.ignore_patterns("operator_token"))
    return target


def flip_byte(path: Path, offset: int) -> None:
    with path.open("r+b") as f:
        f.seek(offset)
        value = f.read(1)[0]
        f.seek(offset)
        f.write(bytes([value ^ 0xFF]))
