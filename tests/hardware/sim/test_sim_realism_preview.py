"""Realism against real DIGIT frames (skipped without them), the preview contact sheet, and the
CLI's line for a full disk (met writing the preview)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from hardware.sim.preview import write_contact_sheet
from hardware.sim.realism import (
    pixel_noise,
    realism_report,
    rim_width,
    sphere_press_diff,
    texture_band,
)
from schemas.sim import NuisanceConfig
from tests.hardware.sim.conftest import REAL_DIGIT_DIR, rig_config

needs_real_frames = pytest.mark.skipif(
    not REAL_DIGIT_DIR.is_dir(), reason="real DIGIT frames not available"
)


@needs_real_frames
def test_realism_against_real_digit_frames() -> None:
    report = realism_report(REAL_DIGIT_DIR)
    assert all(c >= 0.6 for c in report["press_mean_corr_rgb"]), report["summary"]
    assert report["background"]["bg_digit_240x320_tacto.jpg"]["max_region_err"] <= 15.0
    noise = report["pixel_noise"]
    assert abs(noise["sim_median"] - noise["real_median"]) <= 0.5 * noise["real_median"]
    rim = report["rim_width_px"]
    assert abs(rim["sim_median"] - rim["real_median"]) <= 0.3 * rim["real_median"]
    if (REAL_DIGIT_DIR / "texture").is_dir():
        texture = report["texture"]
        assert all(0.5 <= v / texture["real_woven"] <= 2.0 for v in texture["sim"].values())
    assert report["passed"], report["summary"]


@needs_real_frames
def test_realism_fails_a_sim_with_the_old_noise() -> None:
    """The check can fail: the sigma of 7 this sim once had is 3-4x a real DIGIT's."""
    noisy = rig_config(nuisance=NuisanceConfig(tactile_noise_sigma=7.0))
    report = realism_report(REAL_DIGIT_DIR, rig=noisy)
    assert not report["checks"]["noise"] and not report["passed"]
    assert report["checks"]["press"] and report["checks"]["blur"]


def test_pixel_noise_measures_noise_not_smooth_content() -> None:
    rng = np.random.default_rng(0)
    field = rng.uniform(0, 255, (320, 240, 3)).astype(np.float32)
    smooth = np.asarray(cv2.GaussianBlur(field, (0, 0), 12), np.float32)
    noise = rng.standard_normal((320, 240, 3)).astype(np.float32)
    assert pixel_noise(smooth) < 0.2
    assert 2.7 < pixel_noise(smooth + 3.0 * noise) < 3.0  # 0.95 of white noise survives


def test_rim_width_grows_with_blur_and_texture_band_with_contrast() -> None:
    press = sphere_press_diff(45.0)
    blurred = np.asarray(cv2.GaussianBlur(press, (0, 0), 8), np.float32)
    assert rim_width(blurred, (160, 120), 45.0) >= rim_width(press, (160, 120), 45.0) + 5
    rows = np.arange(320, dtype=np.float32)[:, None, None]
    weave = np.sin(2 * np.pi * rows / 12) * np.ones((1, 240, 3), np.float32)
    assert texture_band(4 * weave) == pytest.approx(4 * texture_band(weave), rel=1e-4)
    # a 12 px period survives the w/120 = 2 px blur at exp(-2 pi^2 2^2 / 12^2) = 58 %
    assert texture_band(weave) == pytest.approx(0.707 * 0.58, rel=0.05)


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


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs Linux's /dev/full")
def test_a_full_disk_is_one_line_and_status_1_not_a_traceback() -> None:
    # /dev/full answers every write with ENOSPC, as a full disk does
    cmd = [sys.executable, "-m", "ssvtp.cli", "sim", "preview", "--out", "/dev/full"]
    repo = Path(__file__).resolve().parents[3]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=repo)
    assert proc.returncode == 1
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "no space left on the device" in lines[0], proc.stderr
