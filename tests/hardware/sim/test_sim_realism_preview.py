"""Realism against real DIGIT frames (skipped without them) and the preview contact sheet."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from hardware.sim.preview import write_contact_sheet
from hardware.sim.realism import realism_report
from tests.hardware.sim.conftest import REAL_DIGIT_DIR


@pytest.mark.skipif(not REAL_DIGIT_DIR.is_dir(), reason="real DIGIT frames not available")
def test_realism_against_real_digit_frames() -> None:
    report = realism_report(REAL_DIGIT_DIR)
    assert all(c >= 0.6 for c in report["press_mean_corr_rgb"]), report["summary"]
    assert report["background"]["bg_digit_240x320_tacto.jpg"]["max_region_err"] <= 15.0
    assert report["passed"]


def test_preview_identical_bytes_for_same_seed(tmp_path: Path) -> None:
    a = write_contact_sheet(tmp_path / "a.png", seed=4)
    write_contact_sheet(tmp_path / "b.png", seed=4)
    assert a["pairs"] >= 20 and a["path"].endswith("a.png")
    assert (tmp_path / "a.png").read_bytes() == (tmp_path / "b.png").read_bytes()
    assert all(abs(f - 20.0) < 1.0 for f in a["forces_n"].values())


def test_preview_cli(tmp_path: Path) -> None:
    out = tmp_path / "sheet.png"
    cmd = [sys.executable, "-m", "ssvtp.cli", "sim", "preview", "--out", str(out), "--seed", "1"]
    repo = Path(__file__).resolve().parents[3]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=repo)
    assert proc.returncode == 0, proc.stderr
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
