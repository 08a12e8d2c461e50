"""How close the simulated DIGIT is to real frames: background colours and a sphere press.

Inputs are read from a folder (``../shared/data/digit``, see its SOURCES.md) and never copied into
the project. Two checks:

1. Sphere press. Real: each FOTS contact frame minus the FOTS unit's own background (signed
   arithmetic). Its press centre is the centroid of the region where the smoothed difference
   magnitude exceeds half its peak, and its contact radius ``a`` that region's equivalent radius.
   Sim: a rigid
   sphere of radius ``SPHERE_RADIUS_M`` pressed to the depth that gives the same contact radius
   (Hertz geometry ``depth = a^2 / 2R``), rendered minus the sim background. Both are cropped
   around their centres; the score is the Pearson correlation per RGB channel, each >= 0.6.
2. Background. The mean colour of the simulated no-contact frame in each cell of a 3 x 3 grid
   against the real tacto frame (the unit the gradient coefficients were fitted to; a check of
   the renderer, drift included) must be within 15 levels; the FOTS unit is reported too, for
   information (a different unit: its gradient differs by up to ~30 levels).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from hardware.sim.procedural import F32
from hardware.sim.surface import K_RIGID
from hardware.sim.tactile import (
    TACTILE_COLS,
    TACTILE_MM_PER_PX,
    TACTILE_ROWS,
    ContactPatch,
    background,
    gel_response,
)

SPHERE_RADIUS_M = 0.004  # a calibration ball of 8 mm diameter, the size of the real presses
CROP_HALF_PX = 70
MIN_CHANNEL_CORR = 0.6
MAX_REGION_ERR = 15.0
FOTS_CONTACTS = (
    "FOTS_mlp_calib_digit_0000.png",
    "FOTS_mlp_calib_digit_0009.png",
    "FOTS_mlp_calib_digit_0021.png",
    "FOTS_mlp_calib_digit_0033.png",
    "FOTS_shadow_sphere_1.png",
    "FOTS_shadow_sphere_5.png",
)


def _read_rgb(path: Path) -> npt.NDArray[np.float32]:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise FileNotFoundError(path)
    return img[:, :, ::-1].astype(np.float32)


def press_centre_and_radius(diff: F32) -> tuple[int, int, float]:
    """Centre (row, col) and contact radius (px) of a press from its difference image."""
    mag = np.abs(diff).sum(axis=2)
    sm = cv2.GaussianBlur(mag, (0, 0), 6)
    pr, pc = np.unravel_index(int(np.argmax(sm)), sm.shape)
    # the connected region above half the peak, around the peak; its centroid is the centre
    # (the peak itself sits on the strongest colour lobe, off-centre)
    _, labels = cv2.connectedComponents((sm > 0.5 * sm.max()).astype(np.uint8))
    region = labels == labels[pr, pc]
    rows, cols = np.nonzero(region)
    return int(rows.mean()), int(cols.mean()), float(np.sqrt(region.sum() / np.pi))


def sphere_press_diff(radius_px: float, centre: tuple[int, int] | None = None) -> F32:
    """Simulated press of a rigid sphere with the given contact radius: frame minus background."""
    rows, cols = TACTILE_ROWS, TACTILE_COLS
    cr, cc = centre or (rows // 2, cols // 2)
    pitch = TACTILE_MM_PER_PX / 1000
    R = SPHERE_RADIUS_M  # noqa: N806 - the usual symbol
    a = min(radius_px * pitch, 0.95 * R)
    depth = a * a / (2 * R)
    rr, cc_ = np.mgrid[0:rows, 0:cols].astype(np.float32)
    d2 = ((rr - cr) ** 2 + (cc_ - cc) ** 2) * np.float32(pitch * pitch)
    cap = np.sqrt(np.maximum(np.float32(R * R) - d2, 0)) - np.float32(R)  # 0 at the apex
    height = np.where(d2 < R * R, cap, np.float32(-R)).astype(np.float32)
    patch = ContactPatch.from_arrays(
        height, np.full_like(height, K_RIGID), np.full_like(height, -1.0)
    )
    return gel_response(patch.pressure(-depth))


def _crop(img: F32, r: int, c: int, half: int) -> F32:
    pad = np.pad(img, ((half, half), (half, half), (0, 0)), mode="edge")
    return pad[r : r + 2 * half, c : c + 2 * half]


def _grid_means(img: F32) -> npt.NDArray[np.float64]:
    h, w = img.shape[:2]
    out = np.zeros((3, 3, 3))
    for i in range(3):
        for j in range(3):
            cell = img[i * h // 3 : (i + 1) * h // 3, j * w // 3 : (j + 1) * w // 3]
            out[i, j] = cell.reshape(-1, 3).mean(axis=0)
    return out


def realism_report(real_dir: Path) -> dict[str, Any]:
    """Compare the simulated DIGIT against the real frames in ``real_dir``."""
    real_dir = Path(real_dir)
    summary: list[str] = []
    presses: list[dict[str, Any]] = []
    fots_bg = _read_rgb(real_dir / "bg_digit_240x320_FOTS.png")
    for name in FOTS_CONTACTS:
        path = real_dir / "contact" / name
        if not path.exists():
            continue
        diff = _read_rgb(path) - fots_bg
        r, c, a_px = press_centre_and_radius(diff)
        sim = sphere_press_diff(a_px)
        real_crop = _crop(diff, r, c, CROP_HALF_PX)
        sim_crop = _crop(sim, TACTILE_ROWS // 2, TACTILE_COLS // 2, CROP_HALF_PX)
        corr = [
            float(np.corrcoef(real_crop[..., k].ravel(), sim_crop[..., k].ravel())[0, 1])
            for k in range(3)
        ]
        presses.append(
            {"file": name, "centre_rc": [r, c], "contact_radius_px": a_px, "corr_rgb": corr}
        )
        summary.append(
            f"press {name}: centre ({r},{c}), radius {a_px:.0f} px, corr R/G/B "
            + "/".join(f"{v:.2f}" for v in corr)
        )
    if not presses:
        raise FileNotFoundError(f"no FOTS contact frames under {real_dir / 'contact'}")
    mean_corr = np.mean([p["corr_rgb"] for p in presses], axis=0)
    press_ok = bool(np.all(mean_corr >= MIN_CHANNEL_CORR))
    summary.append(
        "sphere press mean corr R/G/B "
        + "/".join(f"{v:.2f}" for v in mean_corr)
        + f" (target >= {MIN_CHANNEL_CORR} each): {'ok' if press_ok else 'FAIL'}"
    )

    sim_bg = background(0, np.zeros((3, 3)))
    sim_means = _grid_means(sim_bg)
    bg_results: dict[str, Any] = {}
    for name in ("bg_digit_240x320_tacto.jpg", "bg_digit_240x320_FOTS.png"):
        real = _read_rgb(real_dir / name)
        err = np.abs(_grid_means(real) - sim_means)
        bg_results[name] = {
            "max_region_err": float(err.max()),
            "real_mean_rgb": [float(v) for v in real.reshape(-1, 3).mean(axis=0)],
        }
        summary.append(f"background vs {name}: max 3x3 region error {err.max():.1f} levels")
    bg_ok = bool(bg_results["bg_digit_240x320_tacto.jpg"]["max_region_err"] <= MAX_REGION_ERR)
    summary.append(
        f"background (vs tacto, fitted unit) within {MAX_REGION_ERR:.0f} levels: "
        + ("ok" if bg_ok else "FAIL")
    )
    passed = press_ok and bg_ok
    summary.append("realism: " + ("PASSED" if passed else "FAILED"))
    return {
        "passed": passed,
        "summary": summary,
        "press": presses,
        "press_mean_corr_rgb": [float(v) for v in mean_corr],
        "background": bg_results,
        "sim_background_mean_rgb": [float(v) for v in sim_bg.reshape(-1, 3).mean(axis=0)],
        "sim_region_means_rgb": sim_means.tolist(),
    }
