"""A parametric surface: objects over a base cloth, sampled at arbitrary world points.

Each object has geometry (height above the table, metres), appearance (grayscale albedo 0-1, which
need not follow the geometry: a print is seen but not felt), compliance (layer stiffness, N/m^3:
pressure per metre of compression), an optional hidden rigid support (felt through a soft layer,
never seen), an axis-aligned bbox for culling, and ground-truth features.

Why no raster: the tactile sensor resolves 0.05 mm, so a 0.5 m surface would be a 10000 x 10000
raster per channel. Instead every object is an analytic function of (x, y); a render samples only
the ~70k points of its own pixel grid (rotated by the tool yaw), and objects whose bbox misses the
window are never evaluated.

Composition (objects are applied in list order, later ones lie on top):
* layers (fabric patches, towels, foam) add their thickness and texture to what lies beneath and
  replace albedo and stiffness where they cover it (coverage ``m`` in 0-1, soft edges);
* small rigid objects (buttons, zipper teeth, cable, thread, knots) add their profile and replace
  stiffness where they stand;
* wrinkles and ruffles lift what is beneath (height only, softer: air underneath);
* prints change albedo only.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from hardware.sim.procedural import F32, TEXTURES, Polyline, SinusoidSum, smoothstep

# Layer stiffness per unit area (N/m^3). With the gel (hardware.sim.tactile.K_GEL = 2e8) in series,
# cloth gives ~1e8: a pad fully on cloth sinks ~1 mm at 20 N (REFERENCE.md: ~5 mm at 100 N).
K_CLOTH = 2.0e8
K_TERRY = 1.2e8  # pile loops are softer than a flat weave
K_AIR_FOLD = 4.0e7  # a wrinkle or ruffle fold: cloth over air
K_RIGID = 5.0e9  # plastic/metal: buttons, zipper teeth, nuts, table
K_CABLE = 2.0e9  # PVC jacket over copper
K_THREAD = 8.0e8  # a twisted thread, a bit compressible
FOAM_MODULUS = 2.0e5  # Pa, a firm PU foam; layer stiffness = E / local thickness
# PU foam densifies (cells collapse, stiffness jumps) at about 60 % strain: the foam's clearance
# before it "bottoms out" on what lies under it (tactile.BOTTOM_OUT = 0.8 of h - rigid).
FOAM_DENSIFICATION_STRAIN = 0.6

Box = tuple[float, float, float, float]  # x0, y0, x1, y1


@dataclass
class SurfaceSample:
    """Per-point properties. ``rigid`` is the height of the rigid support under the top layer."""

    height: F32
    albedo: F32
    stiffness: F32
    rigid: F32

    @staticmethod
    def empty(n: int) -> SurfaceSample:
        return SurfaceSample(
            height=np.zeros(n, np.float32),
            albedo=np.zeros(n, np.float32),
            stiffness=np.full(n, K_RIGID, np.float32),
            rigid=np.zeros(n, np.float32),
        )

    def take(self, idx: npt.NDArray[np.intp]) -> SurfaceSample:
        return SurfaceSample(
            self.height[idx], self.albedo[idx], self.stiffness[idx], self.rigid[idx]
        )

    def put(self, idx: npt.NDArray[np.intp], sub: SurfaceSample) -> None:
        self.height[idx] = sub.height
        self.albedo[idx] = sub.albedo
        self.stiffness[idx] = sub.stiffness
        self.rigid[idx] = sub.rigid


@dataclass(frozen=True)
class Feature:
    """Ground truth an evaluation needs: where a knot/nut/button/seam/edge is, and what it is.

    The region is a disc (``radius`` around ``x, y``), a band around ``polyline`` of half-width
    ``radius``, or a rotated rectangle (``half_size`` with ``yaw``) when ``half_size`` is set.
    """

    id: int
    kind: str
    label: str
    x: float
    y: float
    radius: float
    polyline: Polyline | None = None
    half_size: tuple[float, float] | None = None
    yaw: float = 0.0
    hidden: bool = False  # felt but not seen (the nut under foam)

    def contains(self, x: F32, y: F32) -> npt.NDArray[np.bool_]:
        if self.polyline is not None:
            d, _, _ = self.polyline.distance(x, y, self.radius)
            out: npt.NDArray[np.bool_] = d <= self.radius
            return out
        if self.half_size is not None:
            u, v = to_local(x, y, self.x, self.y, self.yaw)
            return (np.abs(u) <= self.half_size[0]) & (np.abs(v) <= self.half_size[1])
        return (x - self.x) ** 2 + (y - self.y) ** 2 <= self.radius**2


def to_local(x: F32, y: F32, x0: float, y0: float, yaw: float) -> tuple[F32, F32]:
    """World points in an object's frame (origin x0, y0; u along its yaw)."""
    c, s = np.float32(math.cos(yaw)), np.float32(math.sin(yaw))
    dx = x - np.float32(x0)
    dy = y - np.float32(y0)
    return c * dx + s * dy, c * dy - s * dx


def rect_bbox(x0: float, y0: float, yaw: float, hu: float, hv: float, margin: float = 0.0) -> Box:
    c, s = abs(math.cos(yaw)), abs(math.sin(yaw))
    ex = c * hu + s * hv + margin
    ey = s * hu + c * hv + margin
    return (x0 - ex, y0 - ey, x0 + ex, y0 + ey)


class SurfaceObject(ABC):
    """One thing on the table. ``apply`` updates the sample in place at the given points."""

    kind: str
    label: str
    id: int
    bbox: Box

    @abstractmethod
    def apply(self, x: F32, y: F32, s: SurfaceSample) -> None: ...

    def features(self) -> list[Feature]:
        return []

    def describe(self) -> str:
        return self.label


@dataclass
class FabricPatch(SurfaceObject):
    """A garment panel: a rotated rectangle of textured cloth with soft, slightly raised edges."""

    id: int
    x0: float
    y0: float
    yaw: float
    half_u: float
    half_v: float
    texture: str  # weave | knit | terry | denim
    period: float
    amplitude: float
    thickness: float
    albedo: float
    stiffness: float
    undulation: SinusoidSum
    kind: str = "fabric"
    label: str = ""
    bbox: Box = field(init=False)

    def __post_init__(self) -> None:
        self.bbox = rect_bbox(self.x0, self.y0, self.yaw, self.half_u, self.half_v)
        if not self.label:
            self.label = f"{self.texture} fabric"

    def coverage(self, u: F32, v: F32) -> F32:
        inside = np.minimum(
            np.float32(self.half_u) - np.abs(u), np.float32(self.half_v) - np.abs(v)
        )
        return smoothstep(0.0, 0.0006, inside)

    def apply(self, x: F32, y: F32, s: SurfaceSample) -> None:
        u, v = to_local(x, y, self.x0, self.y0, self.yaw)
        m = self.coverage(u, v)
        tex = TEXTURES[self.texture](u, v, self.period)
        relief = (
            np.float32(self.thickness) + np.float32(self.amplitude) * tex + self.undulation(u, v)
        )
        s.height += m * np.maximum(relief, np.float32(0.0))
        a = np.float32(self.albedo) * (np.float32(0.8) + np.float32(0.4) * tex)
        s.albedo += m * (a - s.albedo)
        s.stiffness += m * (np.float32(self.stiffness) - s.stiffness)

    def features(self) -> list[Feature]:
        return [
            Feature(
                self.id,
                self.kind,
                self.label,
                self.x0,
                self.y0,
                0.0,
                half_size=(self.half_u, self.half_v),
                yaw=self.yaw,
            )
        ]


@dataclass
class Towel(FabricPatch):
    """Terry towel with a hemmed border: a flat-woven band, thicker (folded), then the edge."""

    hem_width: float = 0.008
    kind: str = "towel"

    def apply(self, x: F32, y: F32, s: SurfaceSample) -> None:
        u, v = to_local(x, y, self.x0, self.y0, self.yaw)
        inside = np.minimum(
            np.float32(self.half_u) - np.abs(u), np.float32(self.half_v) - np.abs(v)
        )
        m = smoothstep(0.0, 0.0008, inside)
        hem = np.float32(1.0) - smoothstep(self.hem_width - 0.0005, self.hem_width + 0.0005, inside)
        pile = TEXTURES["terry"](u, v, self.period)
        flat = TEXTURES["weave"](u, v, 0.0006)
        tex = hem * flat + (np.float32(1.0) - hem) * pile
        amp = hem * np.float32(0.00015) + (np.float32(1.0) - hem) * np.float32(self.amplitude)
        thick = np.float32(self.thickness) * (np.float32(1.0) + np.float32(0.3) * hem)
        relief = thick + amp * tex + self.undulation(u, v)
        s.height += m * np.maximum(relief, np.float32(0.0))
        a = np.float32(self.albedo) * (np.float32(0.8) + np.float32(0.4) * tex)
        s.albedo += m * (a - s.albedo)
        k = hem * np.float32(K_CLOTH) + (np.float32(1.0) - hem) * np.float32(self.stiffness)
        s.stiffness += m * (k - s.stiffness)

    def corners(self) -> list[tuple[float, float]]:
        c, sn = math.cos(self.yaw), math.sin(self.yaw)
        out = []
        for su, sv in ((1, 1), (-1, 1), (-1, -1), (1, -1)):
            u, v = su * self.half_u, sv * self.half_v
            out.append((self.x0 + c * u - sn * v, self.y0 + sn * u + c * v))
        return out

    def features(self) -> list[Feature]:
        feats = super().features()
        cs = self.corners()
        for i, (cx, cy) in enumerate(cs):
            feats.append(Feature(self.id, "towel_corner", f"{self.label} corner {i}", cx, cy, 0.01))
        for i in range(4):
            a, b = cs[i], cs[(i + 1) % 4]
            line = Polyline(np.array([a, b], dtype=np.float64))
            mid = line.at(line.length / 2)
            feats.append(
                Feature(
                    self.id, "towel_edge", f"{self.label} edge {i}", mid[0], mid[1], 0.004, line
                )
            )
        return feats


@dataclass
class Seam(SurfaceObject):
    """A seam: a raised ridge of folded seam allowance along a centreline, with a stitch line."""

    id: int
    line: Polyline
    ridge_height: float = 0.001
    half_width: float = 0.003
    stitch_len: float = 0.0025
    stitch_albedo: float = 0.9
    curved: bool = False
    kind: str = "seam"
    label: str = ""
    bbox: Box = field(init=False)

    def __post_init__(self) -> None:
        self.bbox = self.line.bbox(self.half_width)
        if not self.label:
            self.label = "curved seam" if self.curved else "straight seam"

    def apply(self, x: F32, y: F32, s: SurfaceSample) -> None:
        d, arc, _ = self.line.distance(x, y, self.half_width)
        near = np.isfinite(d)
        if not near.any():
            return
        d = np.where(near, d, np.float32(1.0))
        t = np.clip(d / np.float32(self.half_width), 0.0, 1.0)
        ridge = np.float32(self.ridge_height) * np.cos(t * np.float32(np.pi / 2)) ** 2
        # stitches: dashes along the centre, 0.5 mm wide, 75 % of each stitch length
        phase = arc / np.float32(self.stitch_len)
        on = (phase - np.floor(phase)) < np.float32(0.75)
        stitch = (d < np.float32(0.00025)) & on & near
        s.height += np.where(near, ridge, np.float32(0.0)) + np.where(stitch, 0.00025, 0.0).astype(
            np.float32
        )
        s.albedo = np.where(stitch, np.float32(self.stitch_albedo), s.albedo).astype(np.float32)
        s.albedo *= np.float32(1.0) - np.where(near, np.float32(0.15) * (1 - t), 0).astype(
            np.float32
        )

    def features(self) -> list[Feature]:
        mid = self.line.at(self.line.length / 2)
        return [Feature(self.id, self.kind, self.label, mid[0], mid[1], self.half_width, self.line)]


@dataclass
class Button(SurfaceObject):
    """A sewing button: rigid disc with a raised rim, a dished centre and 2 or 4 holes."""

    id: int
    x0: float
    y0: float
    radius: float
    holes: int
    yaw: float = 0.0
    height: float = 0.0025
    albedo: float = 0.85
    kind: str = "button"
    label: str = ""
    bbox: Box = field(init=False)

    def __post_init__(self) -> None:
        r = self.radius
        self.bbox = (self.x0 - r, self.y0 - r, self.x0 + r, self.y0 + r)
        if not self.label:
            self.label = f"{self.holes}-hole button {self.radius * 2000:.0f} mm"

    def apply(self, x: F32, y: F32, s: SurfaceSample) -> None:
        u, v = to_local(x, y, self.x0, self.y0, self.yaw)
        r = np.sqrt(u * u + v * v)
        R = np.float32(self.radius)  # noqa: N806
        m = smoothstep(0.0, 0.0004, R - r)
        rim = smoothstep(0.0, 0.0012, r - R * np.float32(0.6)) * np.float32(0.0005)
        dish = (np.float32(1.0) - (r / R) ** 2) * np.float32(-0.0003)
        h: F32 = (np.float32(self.height) + rim + np.maximum(dish, np.float32(-0.0003))).astype(
            np.float32
        )
        hole_r = np.float32(max(0.0006, 0.12 * self.radius))
        hole_d = np.float32(0.3 * self.radius)
        hole = np.zeros_like(u)
        angles = [0.0, math.pi] if self.holes == 2 else [0.0, math.pi / 2, math.pi, 1.5 * math.pi]
        for ang in angles:
            hx, hy = hole_d * np.float32(math.cos(ang)), hole_d * np.float32(math.sin(ang))
            hr = np.sqrt((u - hx) ** 2 + (v - hy) ** 2)
            hole = np.maximum(hole, smoothstep(0.0, 0.0002, hole_r - hr))
        h = (h * (np.float32(1.0) - hole * np.float32(0.85))).astype(np.float32)
        s.height += m * h
        a = np.float32(self.albedo) * (np.float32(1.0) - np.float32(0.7) * hole)
        s.albedo += m * (a - s.albedo)
        s.stiffness += m * (np.float32(K_RIGID) - s.stiffness)
        s.rigid += m * (s.height - s.rigid)

    def features(self) -> list[Feature]:
        return [Feature(self.id, self.kind, self.label, self.x0, self.y0, self.radius)]


@dataclass
class Zipper(SurfaceObject):
    """A zipper: woven tape on both sides, interlocking metal teeth along the centreline."""

    id: int
    line: Polyline
    tape_half: float = 0.012
    teeth_half: float = 0.003
    pitch: float = 0.002
    kind: str = "zipper"
    label: str = "zipper"
    bbox: Box = field(init=False)

    def __post_init__(self) -> None:
        self.bbox = self.line.bbox(self.tape_half)

    def apply(self, x: F32, y: F32, s: SurfaceSample) -> None:
        d, arc, side = self.line.distance(x, y, self.tape_half)
        near = np.isfinite(d)
        if not near.any():
            return
        d = np.where(near, d, np.float32(1.0))
        tape = smoothstep(0.0, 0.0004, np.float32(self.tape_half) - d) * near
        phase = arc / np.float32(self.pitch) + np.where(side > 0, np.float32(0.5), np.float32(0.0))
        frac = phase - np.floor(phase)
        tooth_profile = np.sin(np.float32(np.pi) * np.clip(frac / np.float32(0.7), 0, 1))
        teeth_zone = smoothstep(0.0, 0.0003, np.float32(self.teeth_half) - d) * near
        tooth = teeth_zone * np.clip(tooth_profile * np.float32(3.0), 0, 1)
        h = tape * np.float32(0.0007) + tooth * np.float32(0.0016)
        s.height += h
        a_tape = np.float32(0.15) + np.float32(0.05) * np.sin(arc * np.float32(6000.0))
        s.albedo += tape * (a_tape - s.albedo)
        s.albedo += tooth * (np.float32(0.8) - s.albedo)
        s.stiffness += tape * (np.float32(K_CLOTH) - s.stiffness)
        s.stiffness += teeth_zone * (np.float32(K_RIGID) - s.stiffness)
        s.rigid += teeth_zone * (s.height - s.rigid)

    def features(self) -> list[Feature]:
        mid = self.line.at(self.line.length / 2)
        return [Feature(self.id, self.kind, self.label, mid[0], mid[1], self.teeth_half, self.line)]


@dataclass
class Strand(SurfaceObject):
    """A round strand lying on the cloth (thread 1 mm, cable 2 mm) with optional knots (beads)."""

    id: int
    line: Polyline
    diameter: float
    albedo: float
    stiffness: float
    knots: tuple[tuple[float, float], ...] = ()  # (arc length, knot diameter)
    kind: str = "thread"
    label: str = "thread"
    bbox: Box = field(init=False)
    _knot_xy: list[tuple[float, float]] = field(init=False)

    def __post_init__(self) -> None:
        reach = self.diameter + max([0.0] + [k for _, k in self.knots])
        self.bbox = self.line.bbox(reach)
        self._knot_xy = [self.line.at(a) for a, _ in self.knots]

    def apply(self, x: F32, y: F32, s: SurfaceSample) -> None:
        r = np.float32(self.diameter / 2)
        d, _, _ = self.line.distance(x, y, float(r))
        on = d < r
        h = np.where(on, r + np.sqrt(np.maximum(r * r - d * d, 0)), np.float32(0.0)).astype(
            np.float32
        )
        m = on.astype(np.float32)
        for (kx, ky), (_, kd) in zip(self._knot_xy, self.knots, strict=True):
            # a knot of size kd stands kd above the strand: a bead of diameter strand + kd
            kr = np.float32((self.diameter + kd) / 2)
            dd = (x - np.float32(kx)) ** 2 + (y - np.float32(ky)) ** 2
            bead = dd < kr * kr
            hb = np.where(bead, kr + np.sqrt(np.maximum(kr * kr - dd, 0)), np.float32(0.0))
            h = np.maximum(h, hb.astype(np.float32))
            m = np.maximum(m, bead.astype(np.float32))
        # the fibre texture along the strand, seen by the camera: albedo stays near the strand's
        s.height += h
        s.albedo += m * (np.float32(self.albedo) - s.albedo)
        s.stiffness += m * (np.float32(self.stiffness) - s.stiffness)

    def features(self) -> list[Feature]:
        mid = self.line.at(self.line.length / 2)
        feats = [Feature(self.id, self.kind, self.label, mid[0], mid[1], self.diameter, self.line)]
        for (kx, ky), (_, kd) in zip(self._knot_xy, self.knots, strict=True):
            feats.append(
                Feature(
                    self.id, "knot", f"{kd * 1000:.0f} mm knot", kx, ky, (self.diameter + kd) / 2
                )
            )
        return feats


@dataclass
class Foam(SurfaceObject):
    """A foam block with a hidden hex nut inside: felt under load, never seen by the camera.

    The foam's layer stiffness is E / (local thickness above the rigid support). Above the nut the
    foam is thinner, so it is stiffer there; a continuum spreads that with depth, which is
    modelled by blending the nut's height in over ~2 mm around its outline (``spread``).
    """

    id: int
    x0: float
    y0: float
    yaw: float
    half_u: float
    half_v: float
    thickness: float
    nut_x: float
    nut_y: float
    nut_yaw: float
    nut_flats: float = 0.0055  # M3 nut: 5.5 mm across flats
    nut_height: float = 0.0024  # M3 nut: 2.4 mm thick
    spread: float = 0.002
    albedo: float = 0.75
    pores: SinusoidSum = field(default_factory=lambda: SinusoidSum((), (), (), ()))
    kind: str = "foam"
    label: str = "foam with hidden nut"
    bbox: Box = field(init=False)

    def __post_init__(self) -> None:
        self.bbox = rect_bbox(self.x0, self.y0, self.yaw, self.half_u, self.half_v)

    def _hex_distance(self, x: F32, y: F32) -> F32:
        u, v = to_local(x, y, self.nut_x, self.nut_y, self.nut_yaw)
        au, av = np.abs(u), np.abs(v)
        apothem = np.float32(self.nut_flats / 2)
        d = np.maximum(av, np.float32(0.866) * au + np.float32(0.5) * av)
        return d - apothem  # < 0 inside

    def apply(self, x: F32, y: F32, s: SurfaceSample) -> None:
        u, v = to_local(x, y, self.x0, self.y0, self.yaw)
        inside = np.minimum(
            np.float32(self.half_u) - np.abs(u), np.float32(self.half_v) - np.abs(v)
        )
        m = smoothstep(0.0, 0.003, inside)  # rounded foam edge
        pores = self.pores(x, y) if self.pores.amp else np.zeros_like(x)
        top = np.float32(self.thickness) * m + pores * m
        hd = self._hex_distance(x, y)
        nut_sharp = (hd < 0).astype(np.float32)
        nut_soft = smoothstep(self.spread, -self.spread, hd)
        base = s.height
        rigid_sharp = base + nut_sharp * np.float32(self.nut_height)
        rigid_soft = base + nut_soft * np.float32(self.nut_height)
        new_h = base + top
        t_eff = np.maximum(new_h - rigid_soft, np.float32(0.0005))
        k = np.float32(FOAM_MODULUS) / t_eff
        s.height = new_h
        a = np.float32(self.albedo) + pores * np.float32(150.0)
        s.albedo += m * (a - s.albedo)
        s.stiffness += m * (k - s.stiffness)
        # where densified foam becomes as stiff as its support: clearance = 0.6 x thickness
        keep = np.float32(1.0 - FOAM_DENSIFICATION_STRAIN / 0.8)
        densified = rigid_sharp + keep * np.maximum(new_h - rigid_sharp, np.float32(0.0))
        s.rigid += m * (densified - s.rigid)

    def features(self) -> list[Feature]:
        return [
            Feature(
                self.id,
                self.kind,
                self.label,
                self.x0,
                self.y0,
                0.0,
                half_size=(self.half_u, self.half_v),
                yaw=self.yaw,
            ),
            Feature(
                self.id,
                "nut",
                "hidden 3 mm hex nut",
                self.nut_x,
                self.nut_y,
                self.nut_flats / 2,
                hidden=True,
            ),
        ]


@dataclass
class Fold(SurfaceObject):
    """A wrinkle (one ridge) or a ruffle (a band of gathered folds) lifting the cloth beneath."""

    id: int
    line: Polyline
    height: float
    half_width: float
    fold_pitch: float = 0.0  # 0: a single wrinkle; > 0: ruffle folds across the band
    kind: str = "wrinkle"
    label: str = "wrinkle"
    bbox: Box = field(init=False)

    def __post_init__(self) -> None:
        self.bbox = self.line.bbox(self.half_width * 1.5)

    def apply(self, x: F32, y: F32, s: SurfaceSample) -> None:
        reach = self.half_width * 1.5
        d, arc, _ = self.line.distance(x, y, reach)
        near = np.isfinite(d)
        if not near.any():
            return
        d = np.where(near, d, np.float32(1e3))
        if self.fold_pitch > 0:
            env = np.float32(1.0) - smoothstep(self.half_width * 0.6, self.half_width, d)
            folds = np.float32(0.5) - np.float32(0.5) * np.cos(
                np.float32(2 * np.pi / self.fold_pitch) * arc
            )
            lift = np.float32(self.height) * env * (np.float32(0.25) + np.float32(0.75) * folds)
        else:
            w = np.float32(self.half_width / 2)
            env = np.exp(-(d * d) / (np.float32(2.0) * w * w))
            lift = np.float32(self.height) * env
        lift = lift.astype(np.float32)
        s.height += lift
        # air under the lifted cloth: softer where lifted by more than ~0.5 mm
        soft = smoothstep(0.0002, 0.001, lift)
        s.stiffness += soft * (np.float32(K_AIR_FOLD) - s.stiffness)

    def features(self) -> list[Feature]:
        mid = self.line.at(self.line.length / 2)
        return [Feature(self.id, self.kind, self.label, mid[0], mid[1], self.half_width, self.line)]


@dataclass
class Print(SurfaceObject):
    """A printed pattern: albedo only (stripes, checks, dots), flat: seen but not felt."""

    id: int
    x0: float
    y0: float
    yaw: float
    half_u: float
    half_v: float
    pattern: str  # stripes | checks | dots
    period: float
    ink: float
    kind: str = "print"
    label: str = ""
    bbox: Box = field(init=False)

    def __post_init__(self) -> None:
        self.bbox = rect_bbox(self.x0, self.y0, self.yaw, self.half_u, self.half_v)
        if not self.label:
            self.label = f"printed {self.pattern}"

    def apply(self, x: F32, y: F32, s: SurfaceSample) -> None:
        u, v = to_local(x, y, self.x0, self.y0, self.yaw)
        inside = (np.abs(u) <= self.half_u) & (np.abs(v) <= self.half_v)
        p = np.float32(self.period)
        if self.pattern == "stripes":
            ink = np.sin(np.float32(2 * np.pi) * u / p) > 0
        elif self.pattern == "checks":
            ink = (np.floor(u / p) + np.floor(v / p)) % 2 == 0
        else:
            fu = u / p - np.floor(u / p) - np.float32(0.5)
            fv = v / p - np.floor(v / p) - np.float32(0.5)
            ink = fu * fu + fv * fv < np.float32(0.09)
        m = (inside & ink).astype(np.float32)
        s.albedo += m * (np.float32(self.ink) - s.albedo)

    def features(self) -> list[Feature]:
        return [
            Feature(
                self.id,
                self.kind,
                self.label,
                self.x0,
                self.y0,
                0.0,
                half_size=(self.half_u, self.half_v),
                yaw=self.yaw,
            )
        ]


@dataclass
class BaseCloth:
    """The cloth covering the whole table, everywhere under the objects."""

    texture: str
    period: float
    amplitude: float
    thickness: float
    albedo: float
    undulation: SinusoidSum

    def sample(self, x: F32, y: F32) -> SurfaceSample:
        tex = TEXTURES[self.texture](x, y, self.period)
        h = np.float32(self.thickness) + np.float32(self.amplitude) * tex + self.undulation(x, y)
        return SurfaceSample(
            height=np.maximum(h, np.float32(0.0)).astype(np.float32),
            albedo=(np.float32(self.albedo) * (np.float32(0.8) + np.float32(0.4) * tex)).astype(
                np.float32
            ),
            stiffness=np.full(x.shape, K_CLOTH, np.float32),
            rigid=np.zeros(x.shape, np.float32),
        )


@dataclass
class Surface:
    """Base cloth plus objects; sample it anywhere, get its ground-truth features."""

    size_m: float
    base: BaseCloth
    objects: list[SurfaceObject]
    description: str = ""

    @property
    def features(self) -> list[Feature]:
        out: list[Feature] = []
        for obj in self.objects:
            out.extend(obj.features())
        return out

    def sample(self, x: F32, y: F32, bounds: Box | None = None, cull: bool = True) -> SurfaceSample:
        """Properties at the points (x, y) (flat float32 arrays of equal length).

        ``bounds`` is the queries' box when the caller knows it (a render window); objects whose
        bbox misses it are skipped, and an object covering only part of it is evaluated on the
        points inside its bbox only. ``cull=False`` evaluates every object everywhere (the
        benchmark's naive reference; results are identical).
        """
        x = np.ascontiguousarray(x, dtype=np.float32).ravel()
        y = np.ascontiguousarray(y, dtype=np.float32).ravel()
        if bounds is None and x.size:
            bounds = (float(x.min()), float(x.max()), float(y.min()), float(y.max()))
            bounds = (bounds[0], bounds[2], bounds[1], bounds[3])
        s = self.base.sample(x, y)
        for obj in self.objects:
            if not cull or bounds is None:
                obj.apply(x, y, s)
                continue
            bx0, by0, bx1, by1 = obj.bbox
            qx0, qy0, qx1, qy1 = bounds
            if bx0 > qx1 or bx1 < qx0 or by0 > qy1 or by1 < qy0:
                continue
            if bx0 <= qx0 and by0 <= qy0 and bx1 >= qx1 and by1 >= qy1:
                obj.apply(x, y, s)
                continue
            idx = np.flatnonzero(
                (x >= np.float32(bx0))
                & (x <= np.float32(bx1))
                & (y >= np.float32(by0))
                & (y <= np.float32(by1))
            )
            if idx.size == 0:
                continue
            sub = s.take(idx)
            obj.apply(x[idx], y[idx], sub)
            s.put(idx, sub)
        return s

    def height_at(self, x: float, y: float) -> float:
        s = self.sample(np.array([x], np.float32), np.array([y], np.float32))
        return float(s.height[0])
