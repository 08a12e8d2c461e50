"""Session fixtures: one real data directory collected on the sim rig (40 pairs, 3 rounds,
10 pairs a shard) and a version of it. Tests that change files work on copies."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from collector.board import StatusBoard
from collector.daemon import CollectorDaemon, initial_status
from dataset.manifest import Manifest
from dataset.versions import DatasetStore, create_version
from hardware.registry import make_rig
from schemas.collector import CollectorConfig, GridConfig
from schemas.rig import RigConfig

PAIRS = 40


def collect(data_dir: Path, pairs: int = PAIRS, per_shard: int = 10) -> Path:
    config = CollectorConfig(
        data_dir=data_dir,
        target_pairs=pairs,
        seed=5,
        auto_reset=True,
        samples_per_shard=per_shard,
        grid=GridConfig(region=(0.0, 0.13, 0.0, 0.13)),  # 16 points a round
        min_free_bytes=0,
    )
    rig = make_rig(RigConfig())
    board = StatusBoard(status=initial_status(config, rig))
    assert CollectorDaemon(config, rig, board).run() == 0
    return data_dir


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
