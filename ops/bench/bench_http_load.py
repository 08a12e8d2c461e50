"""Does HTTP load slow collection? The real ``ssvtp collect`` on the sim rig, with and without
100 status requests per second from another process.

Measures the daemon's acknowledged pairs per second over a quiet window (the baseline, same run)
and over a window with 100 requests/s to ``/api/v1/collector/status``, plus the request latency.

Usage: .venv/bin/python ops/bench/bench_http_load.py [--seconds S] [--rate R] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import IO

import httpx
import numpy as np

URL_LINE = re.compile(r"operator page (http://\S+)")


def _drain(stream: IO[str]) -> None:
    for _ in stream:
        pass


def start_collector(data: Path) -> tuple[subprocess.Popen[str], str]:
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "ssvtp.cli",
            "collect",
            "--data",
            str(data),
            "--port",
            "0",
            "--target",
            "1000000",
            "--auto-reset",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    assert proc.stdout is not None
    for line in proc.stdout:
        if m := URL_LINE.search(line):
            # keep reading its log so the pipe never fills and blocks the collector
            threading.Thread(target=_drain, args=(proc.stdout,), daemon=True).start()
            return proc, m.group(1)
    raise RuntimeError("the collector did not start")


def acknowledged(client: httpx.Client, url: str) -> int:
    count: int = client.get(url + "api/v1/collector/status").json()["acknowledged"]
    return count


def window(
    client: httpx.Client, url: str, seconds: float, rate: float
) -> tuple[float, list[float]]:
    """Pairs/s over the window; with rate > 0 also the latencies of the requests sent."""
    latencies: list[float] = []
    start_count, started = acknowledged(client, url), time.monotonic()
    i = 0
    while (now := time.monotonic()) - started < seconds:
        if rate > 0:
            time.sleep(max(0.0, started + i / rate - now))
            t = time.perf_counter()
            client.get(url + "api/v1/collector/status").raise_for_status()
            latencies.append(time.perf_counter() - t)
            i += 1
        else:
            time.sleep(0.05)
    elapsed = time.monotonic() - started
    return (acknowledged(client, url) - start_count) / elapsed, latencies


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--rate", type=float, default=100.0)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    proc, url = start_collector(Path(tempfile.mkdtemp(prefix="ssvtp-http-")) / "data")
    try:
        with httpx.Client(timeout=10) as client:
            while acknowledged(client, url) < 5:  # past start-up
                time.sleep(0.1)
            quiet1, _ = window(client, url, args.seconds / 2, 0)
            loaded, latencies = window(client, url, args.seconds, args.rate)
            quiet2, _ = window(client, url, args.seconds / 2, 0)
    finally:
        proc.terminate()
        proc.wait(timeout=60)
    quiet = (quiet1 + quiet2) / 2  # before and after, so a drift in speed does not bias it
    ms = np.asarray(latencies) * 1e3
    result = {
        "quiet_pairs_per_s": round(quiet, 2),
        "loaded_pairs_per_s": round(loaded, 2),
        "ratio_loaded_vs_quiet": round(loaded / quiet, 3),
        "requests": len(latencies),
        "achieved_rate": round(len(latencies) / args.seconds, 1),
        "latency_ms_p50": round(float(np.percentile(ms, 50)), 2),
        "latency_ms_p99": round(float(np.percentile(ms, 99)), 2),
        "latency_ms_max": round(float(ms.max()), 2),
    }
    print(
        json.dumps(result, indent=2)
        if args.json
        else f"collection {quiet:.1f} pairs/s quiet, {loaded:.1f} under {args.rate:.0f} req/s "
        f"(ratio {loaded / quiet:.3f}); status latency p50 {result['latency_ms_p50']} ms, "
        f"p99 {result['latency_ms_p99']} ms"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
