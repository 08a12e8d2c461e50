"""What machine a benchmark ran on, for BENCHMARKS.md: one helper every bench script shares.

Bench scripts run as ``python ops/bench/NAME.py``, so this directory is on ``sys.path`` and they
import it as ``machine``.
"""

from __future__ import annotations

import os
import platform
import subprocess


def cpu_model() -> str:
    """``lscpu``'s model name (the CPU as BENCHMARKS.md names it)."""
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=5).stdout
        for line in out.splitlines():
            if line.startswith("Model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def describe() -> str:
    """CPU model, core count and load average: the shared machine's state during a run."""
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    return f"{cpu_model()}, {os.cpu_count()} cores, load average {load}"
