"""Fixtures for collector tests: a small collection configuration on the sim rig."""

from __future__ import annotations

from pathlib import Path

import pytest

SMALL_REGION = "[0.0, 0.13, 0.0, 0.13]"  # 4 x 4 = 16 grid points per round


def small_config_text(data_dir: Path, target: int, samples_per_shard: int = 10) -> str:
    return f"""
[collector]
data_dir = "{data_dir}"
target_pairs = {target}
seed = 11
auto_reset = true
samples_per_shard = {samples_per_shard}
min_free_bytes = 0

[collector.grid]
region = {SMALL_REGION}

[collector.http]
port = 0
"""


@pytest.fixture
def small_config(tmp_path: Path) -> Path:
    path = tmp_path / "collector.toml"
    path.write_text(small_config_text(tmp_path / "data", target=40))
    return path
