"""SIGKILL the real daemon process again and again; nothing acknowledged may be lost or doubled."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from collector.progress import load_index
from schemas.shard_scan import scan_shard
from schemas.shards import INPROGRESS_SUFFIX, SHARD_DIR, TOPIC_SAMPLE
from tests.collector.conftest import small_config_text

SAMPLE_LINE = re.compile(r"^\[sample\] sample (\d{4}-\d{4}) stored")
KILLS = 20
TARGET = 200


class DaemonProcess:
    """``ssvtp collect`` in a subprocess, its output collected line by line."""

    def __init__(self, config: Path) -> None:
        self.lines: list[str] = []
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "ssvtp.cli", "collect", "--config", str(config)],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def acknowledged(self) -> list[str]:
        return [m.group(1) for line in self.lines if (m := SAMPLE_LINE.match(line))]

    def wait_for_samples(self, n: int, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while len(self.acknowledged()) < n:
            if self.proc.poll() is not None or time.monotonic() > deadline:
                return
            time.sleep(0.02)

    def kill(self) -> None:
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=10)
        self._reader.join(timeout=5)


@pytest.mark.slow
def test_sigkill_at_random_moments_loses_nothing_acknowledged(tmp_path: Path) -> None:
    data = tmp_path / "data"
    config = tmp_path / "collector.toml"
    config.write_text(small_config_text(data, target=TARGET, samples_per_shard=7))
    rng = np.random.default_rng(2024)
    acknowledged: list[str] = []
    kills_mid_collection = 0
    repaired_shards = 0
    for _ in range(KILLS):
        daemon = DaemonProcess(config)
        # kill at a random moment: a quarter during start-up (imports, repair, resume),
        # the rest while collecting
        if rng.uniform() < 0.25:
            time.sleep(float(rng.uniform(0.0, 1.0)))
        else:
            daemon.wait_for_samples(1, timeout=30)
            time.sleep(float(rng.uniform(0.0, 0.6)))
        daemon.kill()
        acknowledged += daemon.acknowledged()
        kills_mid_collection += bool(daemon.acknowledged())
        repaired_shards += sum("repaired unfinished shard" in line for line in daemon.lines)
    final = DaemonProcess(config)
    assert final.proc.wait(timeout=240) == 0, "\n".join(final.lines[-30:])
    final._reader.join(timeout=5)
    acknowledged += final.acknowledged()

    # the kills really hit running collection and left shards to repair
    assert kills_mid_collection >= KILLS // 2
    assert repaired_shards >= KILLS // 2
    shard_dir = data / SHARD_DIR
    assert not list(shard_dir.glob(f"*{INPROGRESS_SUFFIX}")), "an unfinished shard was left"
    stored: list[str] = []
    for path in sorted(shard_dir.glob("*.mcap")):
        with path.open("rb") as f:  # the indexed reader must read every shard
            reader = make_reader(f)
            assert reader.get_summary() is not None
            n_indexed = sum(1 for _ in reader.iter_messages(topics=[TOPIC_SAMPLE]))
        scan = scan_shard(path, keep_payloads=False, validate_crcs=True)
        assert scan.finished and len(scan.samples) == n_indexed
        stored += [s.record.sample_id for s in scan.samples]
    assert len(stored) == len(set(stored)), "a sample is stored twice"
    missing = set(acknowledged) - set(stored)
    assert not missing, f"acknowledged samples lost: {sorted(missing)[:5]}"
    index = load_index(shard_dir)
    assert index.acknowledged == TARGET
    assert not index.duplicates
    # no grid point of a round is visited twice (a sample and a skip count alike)
    for state in index.rounds.values():
        assert not state.done & state.skipped
