"""Endurance soak of the collector on the sim rig: an hour of the fastest collection with the
operator page open, watching the process for growth.

    .venv/bin/python ops/soak/memory_soak.py --minutes 60 [--warmup 10] [--keep DIR] [--json]

The real ``ssvtp collect`` process collects with automatic resets as fast as the sim renders;
the operator page is open in headless Chromium (server-sent events, thumbnails, coverage map;
a plain SSE reader stands in where Chromium is missing) and another client polls the status
at ``--poll-hz``. Every minute the collector's resident memory, open file descriptors and
threads are sampled. Finished shards are checked as they appear (CRC-checked linear scan and
indexed read) and then deleted, so an hour of pairs (tens of GB) fits the disk; at the end the
collector gets SIGTERM and the last shards are checked the same way.

Passes when, after the warm-up, none of the three grew more than ``--max-growth`` (10 %; the
median of the last ten minutes against the median of the first ten after the warm-up), the page
and the poller saw no error, and nothing was lost: every sample the collector logged as
acknowledged was in a readable shard, none twice, no unfinished shard left, exit status 0.
Results go into BENCHMARKS.md ("Endurance soak").
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import re
import signal
import statistics
import sys
import tempfile
import threading
import time
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path

import httpx

from collector.soak import CollectorProcess, check_shard
from schemas.shards import INPROGRESS_SUFFIX, SHARD_DIR, SHARD_SUFFIX

CONFIG = """
[collector]
data_dir = "{data}"
target_pairs = 100000000
seed = 11
auto_reset = true
min_free_bytes = 0

[collector.http]
port = 0
"""
URL_LINE = re.compile(r"operator page (http://\S+)")
START_TIMEOUT_S = 600.0  # imports on a busy machine under nice -n 15 take minutes
REPO = Path(__file__).resolve().parents[2]


def repo_module(name: str, folder: Path = REPO) -> object:
    """A module this script's own directory does not hold: the browser set-up of the page
    tests (``tests.browser``) and the bench scripts' ``machine``."""
    if str(folder) not in sys.path:
        sys.path.insert(0, str(folder))
    return importlib.import_module(name)


@dataclass
class Sample:
    minute: float
    rss_mb: float
    fds: int
    threads: int
    acknowledged: int
    load_1min: float  # the shared machine's load average


@dataclass
class Report:
    minutes: float
    warmup: float
    machine: str = ""
    samples: list[Sample] = field(default_factory=list)
    growth: dict[str, float] = field(default_factory=dict)  # after warm-up, relative
    acknowledged: int = 0
    stored: int = 0
    shards_checked: int = 0
    lost: int = 0
    duplicates: int = 0
    unreadable: list[str] = field(default_factory=list)
    unfinished_left: int = 0
    page: str = ""
    page_errors: list[str] = field(default_factory=list)
    polls: int = 0
    poll_errors: int = 0
    final_exit: int | None = None
    ok: bool = False


def process_sample(pid: int, started: float, acknowledged: int) -> Sample:
    status = Path(f"/proc/{pid}/status").read_text()
    fields = dict(line.split(":", 1) for line in status.splitlines() if ":" in line)
    return Sample(
        minute=round((time.monotonic() - started) / 60.0, 2),
        rss_mb=round(int(fields["VmRSS"].split()[0]) / 1024.0, 1),
        fds=len(os.listdir(f"/proc/{pid}/fd")),
        threads=int(fields["Threads"]),
        acknowledged=acknowledged,
        load_1min=round(os.getloadavg()[0], 2),
    )


class ShardChecker(threading.Thread):
    """Checks each finished shard once as it appears, keeps its sample ids, deletes it."""

    def __init__(self, shard_dir: Path, stop: threading.Event) -> None:
        super().__init__(daemon=True)
        self.shard_dir, self.stop_event = shard_dir, stop
        self.ids: Counter[str] = Counter()
        self.checked = 0
        self.problems: list[str] = []
        self._failed: set[Path] = set()

    def run(self) -> None:
        while not self.stop_event.wait(5.0):
            self.sweep()

    def sweep(self) -> None:
        for path in sorted(set(self.shard_dir.glob(f"*{SHARD_SUFFIX}")) - self._failed):
            ids, problem = check_shard(path)
            self.ids.update(ids)
            self.checked += 1
            if problem is not None:
                self.problems.append(problem)
                self._failed.add(path)  # a bad shard stays for a person to look at
                continue
            path.unlink()


class Poller(threading.Thread):
    def __init__(self, url: str, hz: float, stop: threading.Event) -> None:
        super().__init__(daemon=True)
        self.url, self.period, self.stop_event = url, 1.0 / hz, stop
        self.polls = self.errors = 0
        self.last_acknowledged = 0

    def run(self) -> None:
        with httpx.Client(timeout=10) as client:
            while not self.stop_event.wait(self.period):
                try:
                    response = client.get(self.url + "api/v1/collector/status")
                    response.raise_for_status()
                    self.last_acknowledged = int(response.json()["acknowledged"])
                    self.polls += 1
                except httpx.HTTPError:
                    self.errors += 1


class Page(threading.Thread):
    """The operator page in headless Chromium, or an SSE reader where there is none."""

    def __init__(self, url: str, stop: threading.Event) -> None:
        super().__init__(daemon=True)
        self.url, self.stop_event = url, stop
        self.errors: list[str] = []
        self.kind = "chromium"
        self.events = 0

    def run(self) -> None:
        try:
            from playwright.sync_api import sync_playwright

            browser_setup = repo_module("tests.browser")
            chromium: Path = browser_setup.CHROMIUM  # type: ignore[attr-defined]
            args: list[str] = browser_setup.CHROMIUM_ARGS  # type: ignore[attr-defined]
            if not chromium.exists():
                raise ImportError(f"no {chromium}")
        except ImportError:
            self.kind = "sse reader"
            self._read_events()
            return
        with sync_playwright() as playwright:
            browser = playwright.chromium.launch(executable_path=str(chromium), args=args)
            page = browser.new_page(viewport={"width": 390, "height": 844})
            page.on("pageerror", lambda err: self.errors.append(str(err)))
            page.goto(self.url)
            while not self.stop_event.wait(5.0):
                state = page.locator("#connection").inner_text()
                self.events += 1
                if state != "live":  # the page fell back from server-sent events
                    self.errors.append(f"page connection: {state}")
            browser.close()

    def _read_events(self) -> None:
        try:
            with (
                httpx.Client(timeout=httpx.Timeout(30, read=60)) as client,
                client.stream("GET", self.url + "api/v1/collector/events/stream") as stream,
            ):
                for line in stream.iter_lines():
                    self.events += line.startswith("id:")
                    if self.stop_event.is_set():
                        return
        except httpx.HTTPError as err:
            if not self.stop_event.is_set():
                self.errors.append(f"event stream: {err}")


GROWTH_WINDOW = 10  # samples (minutes) at each end of the measured span


def growth(samples: list[Sample], warmup: float, key: str) -> float:
    """Relative growth from the start of the span after the warm-up to its end: the median
    of its last ``GROWTH_WINDOW`` samples against the median of its first (medians, so the
    thread pool's one-thread swings and GC's sawtooth do not read as growth, a leak does)."""
    after = [float(getattr(s, key)) for s in samples if s.minute >= warmup]
    if len(after) < 2:
        return 0.0
    window = max(1, min(GROWTH_WINDOW, len(after) // 2))
    first, last = statistics.median(after[:window]), statistics.median(after[-window:])
    return round((last - first) / first, 4) if first else 0.0


def soak(work: Path, minutes: float, warmup: float, poll_hz: float, max_growth: float) -> Report:
    data = work / "data"
    config = work / "collector.toml"
    config.write_text(CONFIG.format(data=data))
    machine = repo_module("machine", REPO / "ops" / "bench")
    report = Report(minutes=minutes, warmup=warmup, machine=machine.describe())  # type: ignore[attr-defined]
    run = CollectorProcess(config)
    deadline = time.monotonic() + START_TIMEOUT_S
    url = None
    while url is None and time.monotonic() < deadline and run.proc.poll() is None:
        url = next((m.group(1) for line in list(run.lines) if (m := URL_LINE.search(line))), None)
        time.sleep(0.1)
    if url is None:
        run.kill()
        raise SystemExit("the collector did not start:\n" + "\n".join(run.lines[-20:]))
    stop = threading.Event()
    poller, page = Poller(url, poll_hz, stop), Page(url, stop)
    poller.start()
    page.start()
    checker = ShardChecker(data / SHARD_DIR, stop)
    checker.start()
    started = time.monotonic()
    sample_at = started
    while time.monotonic() - started < minutes * 60 and run.proc.poll() is None:
        sample = process_sample(run.proc.pid, started, poller.last_acknowledged)
        report.samples.append(sample)
        print(json.dumps(asdict(sample)), flush=True)
        sample_at += 60.0
        time.sleep(max(0.0, min(sample_at, started + minutes * 60) - time.monotonic()))
    report.samples.append(process_sample(run.proc.pid, started, poller.last_acknowledged))
    stop.set()
    run.proc.send_signal(signal.SIGTERM)
    report.final_exit = run.wait(timeout=120)
    poller.join(15)
    page.join(60)
    checker.join(600)
    checker.sweep()
    acknowledged = set(run.acknowledged())
    report.acknowledged = len(acknowledged)
    report.stored = sum(checker.ids.values())
    report.shards_checked = checker.checked
    report.lost = len(acknowledged - set(checker.ids))
    report.duplicates = sum(n - 1 for n in checker.ids.values() if n > 1)
    report.unreadable = checker.problems
    report.unfinished_left = len(list((data / SHARD_DIR).glob(f"*{INPROGRESS_SUFFIX}")))
    report.page, report.page_errors = page.kind, page.errors
    report.polls, report.poll_errors = poller.polls, poller.errors
    report.growth = {k: growth(report.samples, warmup, k) for k in ("rss_mb", "fds", "threads")}
    report.ok = (
        report.final_exit == 0
        and report.lost == 0
        and report.duplicates == 0
        and not report.unreadable
        and report.unfinished_left == 0
        and not report.page_errors
        and report.poll_errors == 0
        and all(g <= max_growth for g in report.growth.values())
    )
    return report


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--minutes", type=float, default=60.0)
    parser.add_argument("--warmup", type=float, default=10.0, help="minutes before the baseline")
    parser.add_argument("--poll-hz", type=float, default=4.0)
    parser.add_argument("--max-growth", type=float, default=0.10)
    parser.add_argument("--keep", type=Path, help="work here instead of a temporary directory")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    work = args.keep or Path(tempfile.mkdtemp(prefix="ssvtp-memsoak-"))
    work.mkdir(parents=True, exist_ok=True)
    report = soak(work, args.minutes, args.warmup, args.poll_hz, args.max_growth)
    if args.json:
        print(json.dumps(asdict(report), indent=2))
    else:
        first, last = report.samples[0], report.samples[-1]
        print(f"machine: {report.machine}; load average at the end {os.getloadavg()[0]:.1f}")
        print(
            f"{report.minutes:g} min, {report.acknowledged} pairs acknowledged "
            f"({last.acknowledged / max(last.minute, 1e-9) / 60:.1f}/s); RSS {first.rss_mb} -> "
            f"{last.rss_mb} MB, fds {first.fds} -> {last.fds}, threads {first.threads} -> "
            f"{last.threads}; growth after warm-up {report.growth}; lost {report.lost}, "
            f"duplicated {report.duplicates}, unreadable {len(report.unreadable)}; page "
            f"({report.page}) errors {len(report.page_errors)}, polls {report.polls} "
            f"({report.poll_errors} failed); exit {report.final_exit}; "
            f"{'OK' if report.ok else 'FAILED'}"
        )
    return 0 if report.ok else 1


if __name__ == "__main__":
    sys.exit(main())
