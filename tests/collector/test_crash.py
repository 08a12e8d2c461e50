"""SIGKILL the real daemon process again and again; nothing acknowledged may be lost or doubled."""

from __future__ import annotations

from pathlib import Path

import pytest

from collector.progress import load_index
from collector.soak import run_kill_soak
from schemas.shards import SHARD_DIR
from tests.collector.conftest import small_config_text

KILLS = 20
TARGET = 1000  # well above what 20 short runs collect, so every kill lands mid-run


@pytest.mark.slow
def test_sigkill_at_random_moments_loses_nothing_acknowledged(tmp_path: Path) -> None:
    data = tmp_path / "data"
    config = tmp_path / "collector.toml"
    config.write_text(small_config_text(data, target=TARGET, samples_per_shard=7))
    report = run_kill_soak(config, data, kills=KILLS, seed=2024, final_timeout_s=240)
    assert report.final_exit == 0, "\n".join(report.final_output_tail)
    assert not report.unreadable, report.unreadable
    assert not report.lost, f"acknowledged samples lost: {sorted(report.lost)[:5]}"
    assert report.duplicates == 0
    assert report.unfinished_left == 0
    # the kills really hit running collection and left shards to repair, and every unfinished
    # shard a kill left with samples in it was repaired (one killed before its first commit is
    # removed without a repair); counted on disk, since where a kill lands is up to the clock
    assert report.kills_mid_collection >= KILLS // 2
    assert report.left_unfinished >= KILLS // 4
    assert 1 <= report.repairs <= report.left_unfinished
    index = load_index(data / SHARD_DIR)
    assert index.acknowledged == TARGET == len(report.stored)
    assert report.ok
