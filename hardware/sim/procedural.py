"""Procedural building blocks: seeded sinusoid sums, analytic fabric textures, polyline distance.

Everything here is a pure function of world (or object-local) coordinates, so a surface can be
sampled at any point at any resolution without ever holding a raster: the same point always gives
the same value, whichever camera or tactile grid asks for it. All arrays are float32 (half the
memory traffic of float64; 0.05 mm detail over 0.5 m needs only ~1e-4 relative precision).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

F32 = npt.NDArray[np.float32]
TWO_PI = np.float32(2.0 * np.pi)


@dataclass(frozen=True)
class SinusoidSum:
    """sum_i a_i sin(kx_i x + ky_i y + phi_i): band-limited random relief, fixed by a seed."""

    kx: tuple[float, ...]
    ky: tuple[float, ...]
    phase: tuple[float, ...]
    amp: tuple[float, ...]

    @staticmethod
    def random(
        rng: np.random.Generator, n: int, period_range: tuple[float, float], amplitude: float
    ) -> SinusoidSum:
        """``n`` components with periods drawn log-uniformly, total RMS about ``amplitude``."""
        periods = np.exp(rng.uniform(np.log(period_range[0]), np.log(period_range[1]), n))
        angles = rng.uniform(0.0, np.pi, n)
        k = 2.0 * np.pi / periods
        amp = amplitude * np.sqrt(2.0 / n) * np.ones(n)
        return SinusoidSum(
            kx=tuple(float(v) for v in k * np.cos(angles)),
            ky=tuple(float(v) for v in k * np.sin(angles)),
            phase=tuple(float(v) for v in rng.uniform(0.0, 2.0 * np.pi, n)),
            amp=tuple(float(v) for v in amp),
        )

    def __call__(self, x: F32, y: F32) -> F32:
        out = np.zeros_like(x)
        for kx, ky, ph, a in zip(self.kx, self.ky, self.phase, self.amp, strict=True):
            out += np.float32(a) * np.sin(np.float32(kx) * x + np.float32(ky) * y + np.float32(ph))
        return out


# --- fabric textures: height in [0, 1] (times the texture amplitude by the caller) -------------
# Each takes object-local coordinates (u along the warp, v along the weft) in metres and a period.


def weave(u: F32, v: F32, period: float) -> F32:
    """Plain weave: threads over/under in a checkerboard, ridges along both thread directions."""
    k = np.float32(np.pi / period)
    su = np.sin(k * u)
    sv = np.sin(k * v)
    over = np.float32(0.5) + np.float32(0.5) * su * sv
    ridges = np.float32(0.5) * (np.abs(np.cos(k * u)) + np.abs(np.cos(k * v)))
    out: F32 = np.float32(0.6) * over + np.float32(0.4) * (np.float32(1.0) - ridges)
    return out


def knit(u: F32, v: F32, period: float) -> F32:
    """Jersey knit: columns of V-shaped loops (chevrons) along v."""
    col = u / np.float32(period)
    tri = np.abs(col - np.floor(col) - np.float32(0.5))  # 0..0.5 zigzag across each column
    loops = np.float32(0.5) + np.float32(0.5) * np.cos(TWO_PI * (v / np.float32(period) + tri))
    walls = np.float32(0.6) + np.float32(0.4) * np.cos(TWO_PI * col)
    out: F32 = loops * walls
    return out


def terry(u: F32, v: F32, period: float) -> F32:
    """Terry pile: dense loops, modelled as the magnitude of three crossing wave trains."""
    k = np.float32(2.0 * np.pi / period)
    a = np.sin(k * u) + np.sin(k * (np.float32(0.5) * u + np.float32(0.866) * v) + np.float32(1.3))
    a += np.sin(k * (np.float32(-0.5) * u + np.float32(0.866) * v) + np.float32(2.1))
    out: F32 = np.minimum(np.abs(a) * np.float32(0.45), np.float32(1.0))
    return out


def denim(u: F32, v: F32, period: float) -> F32:
    """3/1 twill: diagonal ribs across the cloth, with the warp threads showing along them."""
    rib = np.float32(0.5) + np.float32(0.5) * np.sin(TWO_PI * (u + v) / np.float32(period))
    thread = np.float32(0.75) + np.float32(0.25) * np.cos(TWO_PI * u / np.float32(period * 0.5))
    out: F32 = rib * thread
    return out


TEXTURES = {"weave": weave, "knit": knit, "terry": terry, "denim": denim}


def smoothstep(edge0: float, edge1: float, x: F32) -> F32:
    t = np.clip((x - np.float32(edge0)) / np.float32(edge1 - edge0), 0.0, 1.0).astype(np.float32)
    out: F32 = t * t * (np.float32(3.0) - np.float32(2.0) * t)
    return out


# --- polylines ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Polyline:
    """A centreline (cable, seam, thread, zipper) with cumulative arc length per vertex."""

    points: npt.NDArray[np.float64]  # (n, 2)

    @property
    def cumlen(self) -> npt.NDArray[np.float64]:
        seg = np.hypot(*np.diff(self.points, axis=0).T)
        return np.concatenate([[0.0], np.cumsum(seg)])

    @property
    def length(self) -> float:
        return float(self.cumlen[-1])

    def bbox(self, margin: float) -> tuple[float, float, float, float]:
        lo = self.points.min(axis=0) - margin
        hi = self.points.max(axis=0) + margin
        return (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))

    def at(self, s: float) -> tuple[float, float]:
        """The point at arc length ``s``."""
        cl = self.cumlen
        return (
            float(np.interp(s, cl, self.points[:, 0])),
            float(np.interp(s, cl, self.points[:, 1])),
        )

    def distance(self, x: F32, y: F32, reach: float) -> tuple[F32, F32, F32]:
        """(distance, arc length of the nearest point, signed side) for each query point.

        Only segments whose box, grown by ``reach``, meets the queries' box are examined, so a
        16 mm window over a 30 cm seam costs a few segments, not all of them. Points farther than
        ``reach`` from every examined segment get distance ``inf``.
        """
        n = x.shape[0]
        best = np.full(n, np.inf, dtype=np.float32)
        arc = np.zeros(n, dtype=np.float32)
        side = np.ones(n, dtype=np.float32)
        if n == 0:
            return best, arc, side
        qx0, qx1, qy0, qy1 = float(x.min()), float(x.max()), float(y.min()), float(y.max())
        p = self.points
        cl = self.cumlen
        for i in range(len(p) - 1):
            ax, ay = p[i]
            bx, by = p[i + 1]
            if (
                min(ax, bx) - reach > qx1
                or max(ax, bx) + reach < qx0
                or min(ay, by) - reach > qy1
                or max(ay, by) + reach < qy0
            ):
                continue
            dx, dy = bx - ax, by - ay
            seg_len2 = dx * dx + dy * dy
            if seg_len2 <= 0.0:
                continue
            rx = x - np.float32(ax)
            ry = y - np.float32(ay)
            t = np.clip((rx * np.float32(dx) + ry * np.float32(dy)) / np.float32(seg_len2), 0, 1)
            ex = rx - t * np.float32(dx)
            ey = ry - t * np.float32(dy)
            d = np.sqrt(ex * ex + ey * ey)
            closer = d < best
            best = np.where(closer, d, best)
            arc = np.where(closer, np.float32(cl[i]) + t * np.float32(np.sqrt(seg_len2)), arc)
            cross = np.float32(dx) * ry - np.float32(dy) * rx
            side = np.where(closer, np.where(cross >= 0, 1.0, -1.0).astype(np.float32), side)
        return best, arc, side


def bezier(points: list[tuple[float, float]], n: int = 48) -> Polyline:
    """A smooth curve through control points (a cubic/quadratic Bezier), sampled as a polyline."""
    ctrl = np.asarray(points, dtype=np.float64)
    t = np.linspace(0.0, 1.0, n)[:, None]
    pts = ctrl
    # de Casteljau on all t at once
    layers = [np.repeat(pts[None], n, axis=0)]
    cur = layers[0]
    while cur.shape[1] > 1:
        cur = (1 - t[:, :, None]) * cur[:, :-1] + t[:, :, None] * cur[:, 1:]
    return Polyline(points=cur[:, 0])
