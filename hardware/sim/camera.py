"""Camera rendering: an orthographic, top-down grayscale crop of the surface at a tool pose.

The crop is 256 x 256 px at 0.125 mm/px (32 mm, twice the tactile sensor's 16 mm long side).
The world is sampled on the pixel grid turned by the tool yaw, so a render at yaw t is the yaw-0
render rotated by t up to resampling and noise (tests/hardware/sim check it). The light is fixed
in the room (world frame), vignetting is radial and defocus isotropic, which keeps that true.

Per-round nuisances (drawn by the world from NuisanceConfig): gain, offset, vignetting strength,
defocus sigma; per-frame: sensor noise (a random window into a per-round noise pool, so a frame
costs an add, not 65k normal draws).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
import numpy.typing as npt

from hardware.sim.procedural import F32
from hardware.sim.surface import Box, Surface, SurfaceSample

CAMERA_PX = 256
CAMERA_MM_PER_PX = 0.125
# Room light: from the upper left of the table at 50 degrees elevation, plus ambient. Flat cloth
# renders at its albedo (AMBIENT + DIFFUSE = 1 at the flat normal).
LIGHT_AZIMUTH = math.radians(135.0)
LIGHT_ELEVATION = math.radians(50.0)
AMBIENT = 0.35
DIFFUSE = 0.65


@lru_cache(maxsize=8)
def _tool_grid(rows: int, cols: int, pitch: float) -> tuple[F32, F32]:
    """Tool-frame (u along tool x, v along tool y) of each pixel centre, metres, row-major."""
    c = (np.arange(cols, dtype=np.float32) - np.float32((cols - 1) / 2)) * np.float32(pitch)
    r = (np.float32((rows - 1) / 2) - np.arange(rows, dtype=np.float32)) * np.float32(pitch)
    u = np.broadcast_to(c[None, :], (rows, cols)).ravel().copy()
    v = np.broadcast_to(r[:, None], (rows, cols)).ravel().copy()
    u.flags.writeable = False
    v.flags.writeable = False
    return u, v


def pixel_grid(
    x: float, y: float, yaw: float, rows: int, cols: int, pitch: float
) -> tuple[F32, F32, Box]:
    """World (x, y) of each pixel of an image centred at (x, y) and turned by ``yaw``."""
    u, v = _tool_grid(rows, cols, pitch)
    c, s = np.float32(math.cos(yaw)), np.float32(math.sin(yaw))
    wx = np.float32(x) + c * u - s * v
    wy = np.float32(y) + s * u + c * v
    hu = (cols - 1) / 2 * pitch
    hv = (rows - 1) / 2 * pitch
    ex = abs(math.cos(yaw)) * hu + abs(math.sin(yaw)) * hv
    ey = abs(math.sin(yaw)) * hu + abs(math.cos(yaw)) * hv
    return wx, wy, (x - ex, y - ey, x + ex, y + ey)


@dataclass(frozen=True)
class CameraNuisance:
    gain: float
    offset: float
    vignetting: float
    defocus_px: float
    noise_sigma: float


@lru_cache(maxsize=4)
def _radial2(px: int) -> F32:
    c = (np.arange(px, dtype=np.float32) - np.float32((px - 1) / 2)) / np.float32(px / 2)
    r2 = (c[None, :] ** 2 + c[:, None] ** 2) / np.float32(2.0)  # 1 at the corners
    out: F32 = r2.astype(np.float32)
    out.flags.writeable = False
    return out


def shade(sample: SurfaceSample, yaw: float, px: int, pitch: float) -> F32:
    """Lambertian shading of the height field with the room light; returns radiance 0-1ish."""
    h = (sample.height / np.float32(pitch)).reshape(px, px)
    gc = cv2.Sobel(h, cv2.CV_32F, 1, 0, ksize=1) * np.float32(0.5)  # dh/dcol, pixel units
    gr = cv2.Sobel(h, cv2.CV_32F, 0, 1, ksize=1) * np.float32(0.5)  # dh/drow
    # light in the tool frame: the room light turned by -yaw
    az = LIGHT_AZIMUTH - yaw
    lx = math.cos(LIGHT_ELEVATION) * math.cos(az)
    ly = math.cos(LIGHT_ELEVATION) * math.sin(az)
    lz = math.sin(LIGHT_ELEVATION)
    # normal = (-dh/du, -dh/dv, 1) with u = col, v = -row  ->  (-gc, gr, 1)
    ndotl = (np.float32(-lx) * gc + np.float32(ly) * gr + np.float32(lz)) / np.sqrt(
        gc * gc + gr * gr + np.float32(1.0)
    )
    light = np.float32(AMBIENT) + np.float32(DIFFUSE / lz) * np.maximum(ndotl, np.float32(0.0))
    out: F32 = sample.albedo.reshape(px, px) * light
    return out


def finish(radiance: F32, nuisance: CameraNuisance, noise: F32 | None) -> npt.NDArray[np.uint8]:
    """Optics and sensor: defocus, vignetting, gain/offset, noise, 8-bit quantisation."""
    img = radiance
    if nuisance.defocus_px > 0:
        img = np.asarray(cv2.GaussianBlur(img, (0, 0), nuisance.defocus_px), np.float32)
    px = img.shape[0]
    vig = np.float32(1.0) - np.float32(nuisance.vignetting) * _radial2(px)
    img = img * (vig * np.float32(255.0 * nuisance.gain)) + np.float32(nuisance.offset)
    if noise is not None:
        img = img + noise * np.float32(nuisance.noise_sigma)
    out: npt.NDArray[np.uint8] = np.clip(img + np.float32(0.5), 0, 255).astype(np.uint8)
    return out


def render_camera(
    surface: Surface,
    x: float,
    y: float,
    yaw: float,
    nuisance: CameraNuisance,
    noise: F32 | None,
    cull: bool = True,
    timings: dict[str, float] | None = None,
) -> npt.NDArray[np.uint8]:
    """The camera image centred at (x, y) with the given yaw (a ``CAMERA_PX`` square)."""
    import time

    t0 = time.perf_counter()
    wx, wy, bounds = pixel_grid(x, y, yaw, CAMERA_PX, CAMERA_PX, CAMERA_MM_PER_PX / 1000)
    sample = surface.sample(wx, wy, bounds, cull=cull)
    t1 = time.perf_counter()
    radiance = shade(sample, yaw, CAMERA_PX, CAMERA_MM_PER_PX / 1000)
    t2 = time.perf_counter()
    img = finish(radiance, nuisance, noise)
    t3 = time.perf_counter()
    if timings is not None:
        timings["surface sampling"] = timings.get("surface sampling", 0.0) + (t1 - t0)
        timings["camera shading"] = timings.get("camera shading", 0.0) + (t2 - t1)
        timings["noise and optics"] = timings.get("noise and optics", 0.0) + (t3 - t2)
    return img
