"""Kill soak: SIGKILL a real ``ssvtp collect`` process at random moments and check the shards.

Used by the crash test (a few dozen kills) and by ``ops/soak/kill_soak.py`` (hundreds). After
the kills, one last run collects to the target; then every sample the runs reported as acknowledged
must be stored exactly once, no grid point of a round twice, and every shard finished and
readable by the indexed reader.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from collector.progress import load_index
from collector.shards import unfinished_shards
from schemas.shard_scan import scan_shard
from schemas.shards import SHARD_DIR, TOPIC_SAMPLE

SAMPLE_LINE = re.compile(r"^\[sample\] sample (\d{4}-\d{4}) stored")


class CollectorProcess:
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
        return [m.group(1) for line in list(self.lines) if (m := SAMPLE_LINE.match(line))]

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

    def wait(self, timeout: float) -> int:
        try:
            code = self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:  # never leave a collector running behind a test
            self.kill()
            raise
        self._reader.join(timeout=5)
        return code


@dataclass
class SoakReport:
    kills: int = 0
    kills_mid_collection: int = 0
    repairs: int = 0  # unfinished shards the runs' start-ups said they repaired
    left_unfinished: int = 0  # ``.inprogress`` shards on disk right after each kill
    acknowledged_reported: set[str] = field(default_factory=set)
    stored: list[str] = field(default_factory=list)
    shards: int = 0
    unfinished_left: int = 0
    unreadable: list[str] = field(default_factory=list)
    early_finish: bool = False  # a run reached the target before the last kill
    final_exit: int | None = None
    final_output_tail: list[str] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def lost(self) -> set[str]:
        return self.acknowledged_reported - set(self.stored)

    @property
    def duplicates(self) -> int:
        return len(self.stored) - len(set(self.stored))

    @property
    def ok(self) -> bool:
        return (
            self.final_exit == 0
            and not self.lost
            and self.duplicates == 0
            and self.unfinished_left == 0
            and not self.unreadable
            and not self.early_finish
        )

    def summary(self) -> str:
        return (
            f"{self.kills} kills ({self.kills_mid_collection} mid-collection, "
            f"{self.left_unfinished} left a shard unfinished, {self.repairs} shard repairs) "
            f"in {self.seconds:.0f} s; {len(self.acknowledged_reported)} samples "
            f"reported acknowledged, {len(self.stored)} stored in {self.shards} shards; "
            f"lost {len(self.lost)}, duplicated {self.duplicates}, unfinished shards left "
            f"{self.unfinished_left}, unreadable {len(self.unreadable)}; final exit "
            f"{self.final_exit}"
        )


def run_kill_soak(
    config: Path, data_dir: Path, kills: int, seed: int = 0, final_timeout_s: float = 600.0
) -> SoakReport:
    """Kill ``kills`` times (a quarter during start-up, the rest mid-collection), then finish."""
    rng = np.random.default_rng(seed)
    report = SoakReport()
    started = time.monotonic()
    for _ in range(kills):
        run = CollectorProcess(config)
        if rng.uniform() < 0.25:
            time.sleep(float(rng.uniform(0.0, 1.0)))
        else:
            run.wait_for_samples(1, timeout=30)
            time.sleep(float(rng.uniform(0.0, 0.6)))
        if run.proc.poll() is not None:
            # it reached the target by itself: the kills so far are all there is to test
            report.early_finish = True
            break
        run.kill()
        report.kills += 1
        acked = run.acknowledged()
        report.kills_mid_collection += bool(acked)
        report.acknowledged_reported.update(acked)
        report.repairs += _repairs_logged(run)
        report.left_unfinished += len(unfinished_shards(data_dir / SHARD_DIR))
    final = CollectorProcess(config)
    report.final_exit = final.wait(final_timeout_s)
    report.repairs += _repairs_logged(final)
    report.final_output_tail = final.lines[-20:]
    report.acknowledged_reported.update(final.acknowledged())
    _check_shards(data_dir / SHARD_DIR, report)
    report.seconds = time.monotonic() - started
    return report


def _repairs_logged(run: CollectorProcess) -> int:
    return sum("repaired unfinished shard" in line for line in run.lines)


def check_shard(path: Path) -> tuple[list[str], str | None]:
    """The sample ids of a finished shard, and what is wrong with it (None: nothing): it must
    read through its index and by a CRC-checked linear scan, and both must agree."""
    try:
        with path.open("rb") as f:
            reader = make_reader(f)
            indexed = sum(1 for _ in reader.iter_messages(topics=[TOPIC_SAMPLE]))
        scan = scan_shard(path, keep_payloads=False, validate_crcs=True)
    except Exception as err:  # a finished shard must read; say which one did not
        return [], f"{path.name}: {err}"
    ids = [s.record.sample_id for s in scan.samples]
    if not scan.finished or len(scan.samples) != indexed:
        return ids, f"{path.name}: indexed {indexed}, scanned {len(scan.samples)}"
    return ids, None


def _check_shards(shard_dir: Path, report: SoakReport) -> None:
    report.unfinished_left = len(unfinished_shards(shard_dir))
    for path in sorted(shard_dir.glob("*.mcap")):
        report.shards += 1
        ids, problem = check_shard(path)
        if problem is not None:
            report.unreadable.append(problem)
        report.stored.extend(ids)
    index = load_index(shard_dir)
    for state in index.rounds.values():
        if state.done & state.skipped:
            report.unreadable.append(f"round {state.meta.round}: a point both stored and skipped")
