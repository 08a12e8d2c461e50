"""DIGIT-like tactile rendering: contact from force and compliance, then gel optics.

Contact model (a Winkler bed, per pixel, springs in series):
* the gel pad is a plane at height ``z`` pressed into the surface; penetration
  ``pen = max(0, h - z)``;
* each pixel's pressure is ``k_s * pen`` with ``k_s = 1 / (1/K_GEL + 1/k_layer)`` (gel in series
  with the top layer: cloth, foam over a hidden nut, a rigid button); once the layer is compressed
  to 20 % of its thickness above its rigid support it bottoms out and only the gel gives, slope
  ``K_GEL``. Pressure is continuous, piecewise linear and non-decreasing in depth, so the total
  force grows monotonically and the pad height for a target force has one solution (found by a
  coarse bisection on a sub-sampled grid, then safeguarded Newton steps at full resolution);
* the gel's own compression is ``pressure / K_GEL``, saturating towards ``GEL_SATURATION_M``.

Optics: the compression map is spread like an elastomer, turned into normals, and lit by three
coloured LEDs ~120 degrees apart at low elevation (diffuse + specular), minus the same for a flat
gel, so no contact renders exactly the background. The spread has two scales: the membrane
follows what presses it within its own thickness (``GEL_SPREAD_PX``), and it cannot drop
abruptly beside a pressed indenter, so its surface never lies below a wide smoothing of the
indentation (``GEL_DRAPE_PX``): a press fades out over about a millimetre around its edge, and
valleys narrower than that are partly bridged. The background is a smooth per-channel cubic
gradient like a real DIGIT's (coefficients below) plus faint blotches; per round it drifts; every
frame adds sensor noise with a real DIGIT's spectrum and colour (``NOISE_*``).

Calibrated constants (the only ones fitted against real frames in ../shared/data/digit, checked
by ``ssvtp sim realism``): ``BG_COEFFS`` (least squares to the tacto no-contact frame), the LED
azimuths (read off the real sphere presses: green on the left, red/magenta on the right, blue at
the bottom of the press), ``GEL_SPREAD_PX`` and ``GEL_DRAPE_PX`` (the sphere presses' rim width
and the woven-fabric frames' texture contrast), and the noise constants (the per-pixel residual
of all 70 real frames). Everything else is physical or taken from REFERENCE.md.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
import numpy.typing as npt

from hardware.sim.camera import pixel_grid
from hardware.sim.procedural import F32
from hardware.sim.surface import Surface

TACTILE_ROWS = 320  # along tool -y: 16 mm
TACTILE_COLS = 240  # along tool +x: 12 mm
TACTILE_MM_PER_PX = 0.05
PIXEL_AREA_M2 = (TACTILE_MM_PER_PX / 1000) ** 2
K_GEL = 2.0e8  # N/m^3: ~2.5 mm of silicone with E ~ 0.5 MPa
BOTTOM_OUT = 0.8  # a layer stiffens to the gel's slope after 80 % compression of its thickness
GEL_SATURATION_M = 0.0015  # the gel cannot compress much more than ~1.5 mm
GEL_SPREAD_PX = 3.5  # sigma of the membrane's own spread (0.18 mm)
# sigma of the drape beside an indenter (1 mm): the real sphere presses' rim (10-90 % of the
# radial profile's fall) is 28-44 px wide, median 32.5; with this drape the sim's is 26 px, where
# a single wide Gaussian would wipe out the fabric texture the real frames still show
GEL_DRAPE_PX = 20.0

# Sensor noise, measured on the 70 real frames of ../shared/data/digit (residual = frame minus its
# Gaussian blur of sigma 1.5 px): per-channel std R/G/B 2.10 / 1.25 / 2.37 levels (1.97 overall),
# green anticorrelated with red and blue (the colour matrix after demosaicing), and spatially
# correlated (lag-1 correlation of the residual 0.34 along rows, 0.41 along columns: the Bayer
# interpolation). The sim draws white noise, blurs it by NOISE_CORRELATION_PX (which gives the
# measured lag-1 correlation), and mixes the channels by the Cholesky factor of NOISE_COVARIANCE,
# the residual covariance divided by the share of blurred unit noise that survives the residual
# (0.79). ``NuisanceConfig.tactile_noise_sigma`` scales the result: its default, NOISE_RMS_LEVELS,
# is the noise's own RMS over the channels.
NOISE_CORRELATION_PX = 0.65
NOISE_RESIDUAL_COVARIANCE = np.array(
    [[4.409, -1.004, 0.143], [-1.004, 1.574, -0.714], [0.143, -0.714, 5.605]]
)  # levels^2, RGB, median over the 70 real frames
NOISE_RESIDUAL_SHARE = 0.79  # residual std of unit noise blurred by NOISE_CORRELATION_PX
NOISE_COVARIANCE = NOISE_RESIDUAL_COVARIANCE / NOISE_RESIDUAL_SHARE**2
NOISE_RMS_LEVELS = float(np.sqrt(np.trace(NOISE_COVARIANCE) / 3))  # about 2.5

# LEDs: azimuth in the image plane (0 = towards +col, 90 = towards the top row), elevation.
# Read off the real FOTS sphere presses (angular dipole of each channel's difference around the
# press centre): red ~40, green ~160, blue ~285 degrees.
LED_AZIMUTH_DEG = {"red": 40.0, "green": 160.0, "blue": 285.0}
LED_ELEVATION_DEG = 25.0
# RGB response of each LED (LED spectra overlap a little on the sensor's colour filters)
LED_RGB = np.array(
    [[1.0, 0.12, 0.15], [0.12, 1.0, 0.12], [0.15, 0.15, 1.0]], dtype=np.float32
)  # rows: red, green, blue LED; columns: R, G, B
DIFFUSE_LEVELS = 140.0  # grey levels per unit change of n.L
SPECULAR_LEVELS = 25.0
SHININESS = 12.0

# Background: per channel (R, G, B) coefficients of [1, u, v, u^2, uv, v^2, u^3, v^3, u^2 v, u v^2]
# with u = col in [-1, 1] (left to right), v = row in [-1, 1] (top to bottom). Least squares to
# the real tacto frame bg_digit_240x320_tacto.jpg (MIT, facebookresearch/tacto), rounded.
BG_COEFFS = np.array(
    [
        [131.1, -85.0, -89.9, -41.2, 7.5, -54.3, 33.8, 74.1, 37.8, 53.2],
        [120.7, 25.7, -30.7, -20.0, 4.0, -26.6, -9.1, 18.4, 2.9, -17.7],
        [106.2, -34.9, 13.1, -24.4, -8.8, 1.9, 13.0, -53.1, -10.6, 24.9],
    ],
    dtype=np.float64,
)


@lru_cache(maxsize=2)
def _bg_basis() -> npt.NDArray[np.float64]:
    r, c = np.mgrid[0:TACTILE_ROWS, 0:TACTILE_COLS].astype(np.float64)
    u = (c + 0.5) / TACTILE_COLS * 2 - 1
    v = (r + 0.5) / TACTILE_ROWS * 2 - 1
    return np.stack([np.ones_like(u), u, v, u * u, u * v, v * v, u**3, v**3, u * u * v, u * v * v])


def background(sensor_seed: int, drift: npt.NDArray[np.float64]) -> F32:
    """The no-contact image (float, RGB) of one sensor unit, with a round's drift applied.

    ``drift`` is (3, 3): per channel an offset and a left-right / top-bottom tilt, in levels.
    Faint blotches (a few levels, fixed per sensor unit) imitate the uneven gel coating.
    """
    basis = _bg_basis()
    img = np.einsum("ck,khw->hwc", BG_COEFFS, basis)
    rng = np.random.default_rng([0x5D161, sensor_seed])
    blot_lo = rng.normal(0.0, 1.0, (10, 8, 3))
    blot = cv2.resize(blot_lo, (TACTILE_COLS, TACTILE_ROWS), interpolation=cv2.INTER_CUBIC)
    img += 3.0 * blot
    img += drift[:, 0] + drift[:, 1] * basis[1][..., None] + drift[:, 2] * basis[2][..., None]
    out: F32 = np.clip(img, 0, 255).astype(np.float32)
    return out


@dataclass
class ContactPatch:
    """The surface under the pad (rows x cols), ready for force queries at any pad height."""

    height: F32  # (rows, cols) metres
    k_s: F32  # series stiffness gel + layer, N/m^3
    pen_bottom: F32  # penetration at which the layer bottoms out, metres
    pixel_area_m2: float = PIXEL_AREA_M2  # area each sample stands for (larger when subsampled)

    @staticmethod
    def from_arrays(height: F32, stiffness: F32, rigid: F32) -> ContactPatch:
        k_layer = np.maximum(stiffness, np.float32(1e5))
        k_s = (np.float32(1.0) / (np.float32(1.0 / K_GEL) + np.float32(1.0) / k_layer)).astype(
            np.float32
        )
        clearance = np.float32(BOTTOM_OUT) * np.maximum(height - rigid, np.float32(0.0))
        # the layer's compression is k_s * pen / k_layer; it reaches the clearance at pen_bottom
        pen_bottom = (clearance * k_layer / k_s).astype(np.float32)
        return ContactPatch(height=height, k_s=k_s, pen_bottom=pen_bottom)

    def subsampled(self, step: int) -> ContactPatch:
        """Every ``step``-th pixel each way, areas scaled so forces stay in newtons."""
        return ContactPatch(
            self.height[::step, ::step],
            self.k_s[::step, ::step],
            self.pen_bottom[::step, ::step],
            pixel_area_m2=self.pixel_area_m2 * step * step,
        )

    @property
    def top(self) -> float:
        return float(self.height.max())

    def pressure(self, z: float) -> F32:
        pen = np.maximum(self.height - np.float32(z), np.float32(0.0))
        extra = np.maximum(pen - self.pen_bottom, np.float32(0.0))
        p: F32 = self.k_s * pen + (np.float32(K_GEL) - self.k_s) * extra
        return p

    def force_at(self, z: float) -> float:
        """Total normal force (N) with the pad plane at height ``z``."""
        return float(self.pressure(z).sum(dtype=np.float64)) * self.pixel_area_m2

    def force_slope(self, z: float) -> tuple[float, float]:
        """Force (N) and its stiffness -dF/dz (N/m) at pad height ``z``."""
        pen = np.maximum(self.height - np.float32(z), np.float32(0.0))
        extra = pen - self.pen_bottom
        bottomed = extra > 0
        p = self.k_s * pen + np.where(bottomed, (np.float32(K_GEL) - self.k_s) * extra, 0)
        k = np.where(bottomed, np.float32(K_GEL), np.where(pen > 0, self.k_s, 0))
        return (
            float(p.sum(dtype=np.float64)) * self.pixel_area_m2,
            float(k.sum(dtype=np.float64)) * self.pixel_area_m2,
        )

    def solve_height(self, force_n: float, tol_n: float = 0.02, max_depth: float = 0.02) -> float:
        """The pad height at which the force equals ``force_n`` (deepest ``max_depth``)."""
        top = self.top
        lo, hi = top - max_depth, top  # force(lo) >= target (usually), force(hi) = 0
        # coarse: bisection on every 4th pixel (16x fewer), scaled up
        sub = ContactPatch(self.height[::4, ::4], self.k_s[::4, ::4], self.pen_bottom[::4, ::4])
        a, b = lo, hi
        for _ in range(22):
            mid = 0.5 * (a + b)
            if sub.force_at(mid) * 16.0 > force_n:
                a = mid
            else:
                b = mid
        z = 0.5 * (a + b)
        for _ in range(40):
            f, slope = self.force_slope(z)
            err = f - force_n
            if abs(err) <= tol_n:
                return z
            if err > 0:
                lo = max(lo, z)
            else:
                hi = min(hi, z)
            z_new = z + err / slope if slope > 0 else 0.5 * (lo + hi)
            if not lo < z_new < hi:
                z_new = 0.5 * (lo + hi)
            z = z_new
        return z


def sample_patch(
    surface: Surface, x: float, y: float, yaw: float, cull: bool = True
) -> ContactPatch:
    """The surface under a pad centred at (x, y) turned by ``yaw``."""
    wx, wy, bounds = pixel_grid(x, y, yaw, TACTILE_ROWS, TACTILE_COLS, TACTILE_MM_PER_PX / 1000)
    s = surface.sample(wx, wy, bounds, cull=cull)
    shape = (TACTILE_ROWS, TACTILE_COLS)
    return ContactPatch.from_arrays(
        s.height.reshape(shape), s.stiffness.reshape(shape), s.rigid.reshape(shape)
    )


@lru_cache(maxsize=1)
def _led_vectors() -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    """Unit light vectors (col, up, out-of-gel) and half vectors for a viewer along the axis."""
    el = math.radians(LED_ELEVATION_DEG)
    lights = []
    for name in ("red", "green", "blue"):
        az = math.radians(LED_AZIMUTH_DEG[name])
        lights.append((math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)))
    lv = np.array(lights, dtype=np.float32)
    hv = lv + np.array([0, 0, 1], dtype=np.float32)
    hv /= np.linalg.norm(hv, axis=1, keepdims=True)
    return lv, hv


def gel_response(pressure: F32) -> F32:
    """The colour change (rows, cols, 3; float levels, RGB) caused by a pressure map (Pa)."""
    d = pressure / np.float32(K_GEL)  # gel compression, metres
    sat = np.float32(GEL_SATURATION_M)
    d = sat * np.tanh(d / sat)
    d_px = d * np.float32(1000.0 / TACTILE_MM_PER_PX)
    d_px = np.maximum(
        cv2.GaussianBlur(d_px, (0, 0), GEL_SPREAD_PX), cv2.GaussianBlur(d_px, (0, 0), GEL_DRAPE_PX)
    )
    gc = cv2.Sobel(d_px, cv2.CV_32F, 1, 0, ksize=1) * np.float32(0.5)
    gr = cv2.Sobel(d_px, cv2.CV_32F, 0, 1, ksize=1) * np.float32(0.5)
    # the membrane's indentation d is a height towards the internal camera: n = (-dd/dcol,
    # -dd/dup, 1) = (-gc, gr, 1) in (col, up, out) coordinates
    inv = np.float32(1.0) / np.sqrt(gc * gc + gr * gr + np.float32(1.0))
    nx, ny, nz = -gc * inv, gr * inv, inv
    lv, hv = _led_vectors()
    out = np.zeros((*pressure.shape, 3), np.float32)
    for i in range(3):
        lx, ly, lz = (np.float32(v) for v in lv[i])
        hx, hy, hz = (np.float32(v) for v in hv[i])
        diff = np.maximum(nx * lx + ny * ly + nz * lz, np.float32(0.0)) - lz
        ndoth = np.clip(nx * hx + ny * hy + nz * hz, 0.0, 1.0)
        spec = ndoth ** np.float32(SHININESS) - hz ** np.float32(SHININESS)
        resp = np.float32(DIFFUSE_LEVELS) * diff + np.float32(SPECULAR_LEVELS) * spec
        out += resp[..., None] * LED_RGB[i]
    return out


def sensor_noise(rng: np.random.Generator, rows: int, cols: int) -> F32:
    """A (rows, cols, 3) noise field with a real DIGIT's colour and spatial correlation, scaled so
    its RMS over the channels is 1 (the config's ``tactile_noise_sigma`` multiplies it)."""
    white = rng.standard_normal((rows, cols, 3), np.float32)
    blurred = np.asarray(cv2.GaussianBlur(white, (0, 0), NOISE_CORRELATION_PX), np.float32)
    blurred /= np.float32(blurred.std())
    mix = np.linalg.cholesky(NOISE_COVARIANCE / NOISE_RMS_LEVELS**2).astype(np.float32)
    out: F32 = np.ascontiguousarray(blurred @ mix.T)
    return out


def render_tactile(
    patch: ContactPatch,
    z: float,
    bg: F32,
    noise: F32 | None,
    noise_sigma: float,
    timings: dict[str, float] | None = None,
) -> tuple[npt.NDArray[np.uint8], float]:
    """The RGB frame with the pad at height ``z``, and the force there."""
    t0 = time.perf_counter()
    pressure = patch.pressure(z)
    force = float(pressure.sum(dtype=np.float64)) * PIXEL_AREA_M2
    img = bg + gel_response(pressure) if force > 0 else bg.copy()
    t1 = time.perf_counter()
    if noise is not None:
        img += noise * np.float32(noise_sigma)
    out = np.clip(img + np.float32(0.5), 0, 255).astype(np.uint8)
    t2 = time.perf_counter()
    if timings is not None:
        timings["tactile shading"] = timings.get("tactile shading", 0.0) + (t1 - t0)
        timings["noise and optics"] = timings.get("noise and optics", 0.0) + (t2 - t1)
    return out, force
