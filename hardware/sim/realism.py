"""How close the simulated DIGIT is to real frames: background, sphere press, noise, blur, texture.

Inputs are read from a folder (``../shared/data/digit``, see its SOURCES.md) and never copied into
the project. Five checks, each against a measured real figure (``REALISM_TARGETS`` says how
close is close enough):

1. Sphere press shape. Real: each FOTS contact frame minus the FOTS unit's own background (signed
   arithmetic). Its press centre is the centroid of the region where the smoothed difference
   magnitude exceeds half its peak, and its contact radius ``a`` that region's equivalent radius.
   Sim: a rigid sphere of radius ``SPHERE_RADIUS_M`` pressed to the depth that gives the same
   contact radius (Hertz geometry ``depth = a^2 / 2R``), rendered minus the sim background. Both
   are cropped around their centres; the score is the Pearson correlation per RGB channel.
2. Background. The mean colour of the simulated no-contact frame in each cell of a 3 x 3 grid
   against the real tacto frame (the unit the gradient coefficients were fitted to; a check of
   the renderer, drift included); the FOTS unit is reported too, for information (a different
   unit: its gradient differs by up to ~30 levels).
3. Pixel noise. The per-pixel residual (frame minus its Gaussian blur of sigma 1.5 px; std over
   the frame without a 4 px border, 0-255 levels) of every real frame against that of sim frames
   at 20 N on fabrics, a seam and foam, and with no contact.
4. Gel blur. The width of the sphere press's rim: the radial profile of the difference
   magnitude about the press centre, minus its level far outside (beyond 1.6 a), from its peak
   down; the distance between where it falls below 90 % and below 10 % of the peak. Real presses
   against the sim's presses of the same contact radii (medians).
5. Texture contrast. The band between blur(w/120) and blur(w/10) of the frame minus its
   no-contact frame (std, levels) on the real woven fabric (``texture/*laptop_bag_*``, minus the
   median frame of its unit: the set has no no-contact frame) against the sim's weave, knit and
   denim at 20 N (minus the round's background). Skipped, and said so, without ``texture/``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from hardware.sim.procedural import F32
from hardware.sim.scenes import single_object_surface
from hardware.sim.surface import K_RIGID
from hardware.sim.tactile import (
    TACTILE_COLS,
    TACTILE_MM_PER_PX,
    TACTILE_ROWS,
    ContactPatch,
    background,
    gel_response,
)
from schemas.rig import RigConfig

SPHERE_RADIUS_M = 0.004  # a calibration ball of 8 mm diameter, the size of the real presses
CROP_HALF_PX = 70
FOTS_CONTACTS = (
    "FOTS_mlp_calib_digit_0000.png",
    "FOTS_mlp_calib_digit_0009.png",
    "FOTS_mlp_calib_digit_0021.png",
    "FOTS_mlp_calib_digit_0033.png",
    "FOTS_shadow_sphere_1.png",
    "FOTS_shadow_sphere_5.png",
)
RESIDUAL_SIGMA_PX = 1.5
RESIDUAL_BORDER_PX = 4
SIM_NOISE_KINDS = ("weave", "knit", "denim", "seam_straight", "foam")
SIM_TEXTURE_KINDS = ("weave", "knit", "denim")
SIM_SEEDS = (0, 1, 2)
STAMP_FORCE_N = 20.0
REAL_WOVEN = "laptop_bag"  # texture/SOURCES.md: woven bag fabric


@dataclass(frozen=True)
class Targets:
    min_channel_corr: float = 0.6  # press shape, each RGB channel
    max_region_err: float = 15.0  # background, levels
    noise_tolerance: float = 0.5  # sim median residual within +-50 % of the real median
    blur_tolerance: float = 0.3  # sim median rim width within +-30 % of the real median
    texture_factor: float = 2.0  # each sim fabric's contrast within x/÷ 2 of the real woven's


REALISM_TARGETS = Targets()


def _read_rgb(path: Path) -> npt.NDArray[np.float32]:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise FileNotFoundError(path)
    return img[:, :, ::-1].astype(np.float32)


# --- the measurements, the same for real and simulated frames --------------------------------


def pixel_noise(frame: F32) -> float:
    """Std of the frame minus its Gaussian blur (sigma 1.5 px), border excluded, levels."""
    residual = frame - cv2.GaussianBlur(frame, (0, 0), RESIDUAL_SIGMA_PX)
    b = RESIDUAL_BORDER_PX
    return float(residual[b:-b, b:-b].std())


def texture_band(diff: F32) -> float:
    """Std of blur(w/120) - blur(w/10) of a frame-minus-no-contact difference, levels."""
    width = diff.shape[1]
    fine = cv2.GaussianBlur(diff, (0, 0), width / 120)
    coarse = cv2.GaussianBlur(diff, (0, 0), width / 10)
    return float((fine - coarse).std())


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


def radial_profile(magnitude: F32, centre: tuple[int, int], radius_px: int) -> F32:
    """Mean of ``magnitude`` in 1 px rings about ``centre``, out to ``radius_px``."""
    rr, cc = np.mgrid[0 : magnitude.shape[0], 0 : magnitude.shape[1]]
    ring = np.hypot(rr - centre[0], cc - centre[1]).astype(np.int64)
    inside = ring < radius_px
    sums = np.bincount(ring[inside], weights=magnitude[inside], minlength=radius_px)
    counts = np.bincount(ring[inside], minlength=radius_px)
    out: F32 = np.where(counts > 0, sums / np.maximum(counts, 1), np.nan).astype(np.float32)
    return out


def rim_width(diff: F32, centre: tuple[int, int], contact_radius_px: float) -> float:
    """10-90 % width (px) of the fall of a press's radial profile beyond its peak."""
    a = contact_radius_px
    profile = radial_profile(np.sqrt((diff**2).sum(axis=2)), centre, int(2.2 * a))
    profile = profile - np.nanmedian(profile[int(1.6 * a) :])
    lo, hi = int(0.5 * a), int(1.4 * a)
    peak_at = lo + int(np.nanargmax(profile[lo:hi]))
    peak = profile[peak_at]
    beyond = profile[peak_at:]
    r90 = int(np.argmax(beyond < 0.9 * peak))
    r10 = int(np.argmax(beyond < 0.1 * peak))
    return float(r10 - r90)


# --- the simulated side -----------------------------------------------------------------------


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


def sim_stamp(rig: RigConfig, kind: str, seed: int) -> tuple[F32, F32]:
    """A sim tactile frame pressed to 20 N on one object of ``kind`` (float RGB, with the rig's
    noise), and that round's noiseless no-contact frame."""
    from hardware.sim.world import SimWorld  # the world imports this package's renderers

    world = SimWorld(rig)
    world.new_round(seed)
    surface, (x, y) = single_object_surface(kind, seed)
    world.surface = surface
    world._layout_version += 1  # new surface: drop the cached contact patch
    yaw = 0.3 + seed  # any yaw: the weave must not line up with the pixel grid
    z = world.pad_height_for_force(x, y, yaw, STAMP_FORCE_N)
    world.tcp = world.tcp.model_copy(update={"x": x, "y": y, "z": z, "yaw": yaw})
    frame, _ = world.render_tactile()
    return frame.astype(np.float32), world.round.tactile_background


def sim_no_contact(rig: RigConfig, seed: int) -> F32:
    from hardware.sim.world import SimWorld

    world = SimWorld(rig)
    world.new_round(seed)
    frame, _ = world.render_tactile(world.tcp.model_copy(update={"z": 0.05}))
    return frame.astype(np.float32)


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


def _within(value: float, reference: float, tolerance: float) -> bool:
    return abs(value - reference) <= tolerance * reference


# --- the report -------------------------------------------------------------------------------


def realism_report(
    real_dir: Path, rig: RigConfig | None = None, targets: Targets = REALISM_TARGETS
) -> dict[str, Any]:
    """Compare the simulated DIGIT (of ``rig``, default: the default sim rig) against the real
    frames in ``real_dir``."""
    real_dir = Path(real_dir)
    rig = rig or RigConfig()
    summary: list[str] = []
    checks: dict[str, bool] = {}

    # 1 and 4: sphere presses (shape, rim width)
    presses: list[dict[str, Any]] = []
    fots_bg = _read_rgb(real_dir / "bg_digit_240x320_FOTS.png")
    for name in FOTS_CONTACTS:
        path = real_dir / "contact" / name
        if not path.exists():
            continue
        diff = _read_rgb(path) - fots_bg
        r, c, a_px = press_centre_and_radius(diff)
        sim = sphere_press_diff(a_px)
        sim_centre = (TACTILE_ROWS // 2, TACTILE_COLS // 2)
        real_crop = _crop(diff, r, c, CROP_HALF_PX)
        sim_crop = _crop(sim, *sim_centre, CROP_HALF_PX)
        corr = [
            float(np.corrcoef(real_crop[..., k].ravel(), sim_crop[..., k].ravel())[0, 1])
            for k in range(3)
        ]
        presses.append(
            {
                "file": name,
                "centre_rc": [r, c],
                "contact_radius_px": a_px,
                "corr_rgb": corr,
                "rim_width_px": rim_width(diff, (r, c), a_px),
                "sim_rim_width_px": rim_width(sim, sim_centre, a_px),
            }
        )
        summary.append(
            f"press {name}: centre ({r},{c}), radius {a_px:.0f} px, corr R/G/B "
            + "/".join(f"{v:.2f}" for v in corr)
            + f", rim {presses[-1]['rim_width_px']:.0f} px"
            + f" (sim {presses[-1]['sim_rim_width_px']:.0f})"
        )
    if not presses:
        raise FileNotFoundError(f"no FOTS contact frames under {real_dir / 'contact'}")
    mean_corr = np.mean([p["corr_rgb"] for p in presses], axis=0)
    checks["press"] = bool(np.all(mean_corr >= targets.min_channel_corr))
    summary.append(
        "sphere press mean corr R/G/B "
        + "/".join(f"{v:.2f}" for v in mean_corr)
        + f" (target >= {targets.min_channel_corr} each): {'ok' if checks['press'] else 'FAIL'}"
    )
    real_rim = float(np.median([p["rim_width_px"] for p in presses]))
    sim_rim = float(np.median([p["sim_rim_width_px"] for p in presses]))
    checks["blur"] = _within(sim_rim, real_rim, targets.blur_tolerance)
    summary.append(
        f"gel blur: press rim 10-90 % width, median sim {sim_rim:.1f} px, real {real_rim:.1f} px "
        f"(target within {targets.blur_tolerance:.0%}): {'ok' if checks['blur'] else 'FAIL'}"
    )

    # 2: background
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
    checks["background"] = bool(
        bg_results["bg_digit_240x320_tacto.jpg"]["max_region_err"] <= targets.max_region_err
    )
    summary.append(
        f"background (vs tacto, fitted unit) within {targets.max_region_err:.0f} levels: "
        + ("ok" if checks["background"] else "FAIL")
    )

    # 3: pixel noise
    real_frames = sorted(real_dir.glob("*.png")) + sorted(real_dir.glob("*/*.png"))
    real_noise = {p.name: pixel_noise(_read_rgb(p)) for p in real_frames}
    sim_noise: dict[str, float] = {}
    stamps: dict[tuple[str, int], tuple[F32, F32]] = {}
    for kind in SIM_NOISE_KINDS:
        for seed in SIM_SEEDS:
            stamps[kind, seed] = sim_stamp(rig, kind, seed)
        sim_noise[kind] = float(np.mean([pixel_noise(stamps[kind, s][0]) for s in SIM_SEEDS]))
    sim_noise["no contact"] = float(
        np.mean([pixel_noise(sim_no_contact(rig, s)) for s in SIM_SEEDS])
    )
    real_noise_median = float(np.median(list(real_noise.values())))
    sim_noise_median = float(np.median(list(sim_noise.values())))
    checks["noise"] = _within(sim_noise_median, real_noise_median, targets.noise_tolerance)
    summary.append(
        f"pixel noise: residual std, sim median {sim_noise_median:.2f} ("
        + ", ".join(f"{k} {v:.2f}" for k, v in sim_noise.items())
        + f"), real median {real_noise_median:.2f} over {len(real_noise)} frames "
        f"({min(real_noise.values()):.2f}-{max(real_noise.values()):.2f}) "
        f"(target within {targets.noise_tolerance:.0%}): {'ok' if checks['noise'] else 'FAIL'}"
    )

    # 5: texture contrast
    texture: dict[str, Any] = {"measured": False}
    woven = sorted((real_dir / "texture").glob(f"*_{REAL_WOVEN}_[0-9]*.png"))
    if woven:
        bands = []
        for unit in sorted({p.name.split("_")[0] for p in woven}):
            frames = [_read_rgb(p) for p in sorted((real_dir / "texture").glob(f"{unit}_*.png"))]
            median = np.median(np.stack(frames), axis=0)
            bands += [texture_band(_read_rgb(p) - median) for p in woven if p.name.startswith(unit)]
        real_band = float(np.mean(bands))
        sim_band = {
            kind: float(np.mean([texture_band(np.subtract(*stamps[kind, s])) for s in SIM_SEEDS]))
            for kind in SIM_TEXTURE_KINDS
        }
        factor = targets.texture_factor
        checks["texture"] = all(
            real_band / factor <= v <= real_band * factor for v in sim_band.values()
        )
        texture = {
            "measured": True,
            "real_woven": real_band,
            "real_frames": len(bands),
            "sim": sim_band,
        }
        summary.append(
            "texture contrast at 20 N: sim "
            + ", ".join(f"{k} {v:.2f}" for k, v in sim_band.items())
            + f"; real woven fabric {real_band:.2f} over {len(bands)} frames (target within "
            f"x{factor:g}): {'ok' if checks['texture'] else 'FAIL'}"
        )
    else:
        summary.append(f"texture contrast: not measured (no {real_dir / 'texture'} frames)")

    passed = all(checks.values())
    summary.append("realism: " + ("PASSED" if passed else "FAILED"))
    return {
        "passed": passed,
        "checks": checks,
        "summary": summary,
        "press": presses,
        "press_mean_corr_rgb": [float(v) for v in mean_corr],
        "rim_width_px": {"real_median": real_rim, "sim_median": sim_rim},
        "background": bg_results,
        "pixel_noise": {
            "real_median": real_noise_median,
            "sim_median": sim_noise_median,
            "real": real_noise,
            "sim": sim_noise,
        },
        "texture": texture,
        "sim_background_mean_rgb": [float(v) for v in sim_bg.reshape(-1, 3).mean(axis=0)],
        "sim_region_means_rgb": sim_means.tolist(),
    }
