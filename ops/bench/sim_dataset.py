"""A dataset version collected by the real daemon on the sim rig, for the data benchmarks:
what a lab would have after a night's collection, only smaller."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from collector.board import StatusBoard
from collector.daemon import CollectorDaemon, initial_status
from dataset.versions import create_version
from hardware.registry import make_rig
from schemas.collector import CollectorConfig, GridConfig
from schemas.rig import RigConfig


def collect_dataset(
    root: Path, pairs: int, region: tuple[float, float, float, float], **collector: Any
) -> Path:
    """Collect ``pairs`` pairs over ``region`` into ``root/data`` and freeze them into one
    version with nothing held out; ``collector`` overrides other collector settings."""
    config = CollectorConfig(
        data_dir=root / "data",
        target_pairs=pairs,
        seed=1,
        auto_reset=True,
        grid=GridConfig(region=region),
        min_free_bytes=0,
        **collector,
    )
    rig = make_rig(RigConfig())
    CollectorDaemon(config, rig, StatusBoard(status=initial_status(config, rig))).run()
    create_version(config.data_dir, test_fraction=0.0)
    return config.data_dir
