"""Real shards for tests: the collector daemon on the sim rig, a small grid, auto-reset."""

from __future__ import annotations

from pathlib import Path

from collector.board import StatusBoard
from collector.daemon import CollectorDaemon, initial_status
from hardware.registry import make_rig
from schemas.collector import CollectorConfig, GridConfig
from schemas.rig import RigConfig

SMALL_REGION = (0.0, 0.13, 0.0, 0.13)  # 16 grid points a round


def collect_sim_shards(data_dir: Path, pairs: int, per_shard: int = 10, seed: int = 5) -> Path:
    """Run the collector up to ``pairs`` acknowledged pairs (it resumes from what is there)."""
    config = CollectorConfig(
        data_dir=data_dir,
        target_pairs=pairs,
        seed=seed,
        auto_reset=True,
        samples_per_shard=per_shard,
        grid=GridConfig(region=SMALL_REGION),
        min_free_bytes=0,
    )
    rig = make_rig(RigConfig())
    board = StatusBoard(status=initial_status(config, rig))
    assert CollectorDaemon(config, rig, board).run() == 0
    return data_dir
