"""Surfaces from a :class:`~schemas.sim.SceneConfig`: the random collection layout and task presets.

Every layout is a pure function of (preset, seed, size): ``build_surface`` draws from one
``numpy.random.Generator`` seeded with both, so the same config always gives the same objects in
the same places. Objects lie in stable poses (flat on the table, any yaw).

Presets expose the ground truth later evaluation needs through ``Surface.features``: knots, the
hidden nut, buttons, the zipper/cable/seam/ruffle centrelines (``Feature.polyline``), towel edges
(polylines) and corners (points).
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Callable

import numpy as np

from hardware.sim.procedural import Polyline, SinusoidSum, bezier
from hardware.sim.surface import (
    K_CABLE,
    K_CLOTH,
    K_TERRY,
    K_THREAD,
    BaseCloth,
    Button,
    FabricPatch,
    Foam,
    Fold,
    Print,
    Seam,
    Strand,
    Surface,
    SurfaceObject,
    Towel,
    to_local,
)
from schemas.sim import DEFAULT_OBJECT_RATES, SceneConfig

TEXTURE_PARAMS: dict[str, tuple[tuple[float, float], float, float]] = {
    # texture: (period range m, relief amplitude m, stiffness N/m^3)
    "weave": ((0.0005, 0.0009), 0.00012, K_CLOTH),
    "knit": ((0.0008, 0.0014), 0.0002, K_CLOTH * 0.8),
    "terry": ((0.0012, 0.0018), 0.0006, K_TERRY),
    "denim": ((0.0007, 0.0011), 0.00018, K_CLOTH * 1.3),
}

RANDOM_KINDS = (
    "fabric",
    "fabric",
    "towel",
    "seam",
    "button",
    "zipper",
    "thread",
    "cable",
    "foam",
    "ruffle",
    "wrinkle",
    "print",
    "black_thread",
)  # fmt: skip  (the default rates, drawn this way so that old layouts stay as they were)


class _Builder:
    """Draws objects with fresh ids from one generator."""

    def __init__(self, rng: np.random.Generator, size: float) -> None:
        self.rng = rng
        self.size = size
        self.objects: list[SurfaceObject] = []

    def _id(self) -> int:
        return len(self.objects) + 1

    def add(self, obj: SurfaceObject) -> SurfaceObject:
        self.objects.append(obj)
        return obj

    def undulation(self, amp: float = 0.0003) -> SinusoidSum:
        return SinusoidSum.random(self.rng, 3, (0.02, 0.08), amp)

    def point(self, margin: float = 0.04) -> tuple[float, float]:
        lo, hi = margin, self.size - margin
        return float(self.rng.uniform(lo, hi)), float(self.rng.uniform(lo, hi))

    def curve(
        self, x: float, y: float, length: float, bend: float, yaw: float | None = None
    ) -> Polyline:
        """A smooth curve of about ``length`` through (x, y), bent sideways by ``bend`` (m)."""
        a = float(self.rng.uniform(0, math.pi)) if yaw is None else yaw
        c, s = math.cos(a), math.sin(a)
        b1, b2 = self.rng.uniform(-bend, bend, 2)
        pts = []
        for t, off in ((-0.5, 0.0), (-0.17, b1), (0.17, b2), (0.5, 0.0)):
            pts.append((x + c * t * length - s * off, y + s * t * length + c * off))
        return bezier(pts)

    # --- one factory per kind ---------------------------------------------------------------

    def fabric(
        self, x: float, y: float, texture: str | None = None, albedo: float | None = None,
        half: tuple[float, float] | None = None, label: str = "",
    ) -> FabricPatch:  # fmt: skip
        tex = texture or str(self.rng.choice(["weave", "knit", "terry", "denim"]))
        (p0, p1), amp, k = TEXTURE_PARAMS[tex]
        hu, hv = half or (float(self.rng.uniform(0.04, 0.12)), float(self.rng.uniform(0.04, 0.12)))
        alb = albedo if albedo is not None else float(self.rng.uniform(0.15, 0.85))
        obj = FabricPatch(
            id=self._id(), x0=x, y0=y, yaw=float(self.rng.uniform(0, math.pi)), half_u=hu,
            half_v=hv, texture=tex, period=float(self.rng.uniform(p0, p1)), amplitude=amp,
            thickness=float(self.rng.uniform(0.0004, 0.0009)), albedo=alb, stiffness=k,
            undulation=self.undulation(), label=label,
        )  # fmt: skip
        self.add(obj)
        return obj

    def towel(self, x: float, y: float, yaw: float | None = None) -> Towel:
        obj = Towel(
            id=self._id(), x0=x, y0=y,
            yaw=float(self.rng.uniform(0, math.pi)) if yaw is None else yaw,
            half_u=float(self.rng.uniform(0.05, 0.1)), half_v=float(self.rng.uniform(0.05, 0.1)),
            texture="terry", period=float(self.rng.uniform(0.0012, 0.0018)), amplitude=0.0006,
            thickness=0.0025, albedo=float(self.rng.uniform(0.4, 0.9)), stiffness=K_TERRY,
            undulation=self.undulation(0.0004), label="terry towel",
        )  # fmt: skip
        self.add(obj)
        return obj

    def seam(self, x: float, y: float, curved: bool | None = None) -> Seam:
        curved = bool(self.rng.random() < 0.5) if curved is None else curved
        line = self.curve(x, y, float(self.rng.uniform(0.08, 0.2)), 0.03 if curved else 0.0)
        obj = Seam(
            id=self._id(), line=line, ridge_height=float(self.rng.uniform(0.0007, 0.0013)),
            half_width=float(self.rng.uniform(0.0025, 0.004)),
            stitch_albedo=float(self.rng.uniform(0.1, 0.95)), curved=curved,
        )  # fmt: skip
        self.add(obj)
        return obj

    def button(
        self, x: float, y: float, holes: int | None = None, radius: float | None = None
    ) -> Button:
        obj = Button(
            id=self._id(), x0=x, y0=y,
            radius=radius or float(self.rng.choice([0.005, 0.0065, 0.008, 0.011])),
            holes=int(self.rng.choice([2, 4])) if holes is None else holes,
            yaw=float(self.rng.uniform(0, math.pi)), height=float(self.rng.uniform(0.002, 0.003)),
            albedo=float(self.rng.uniform(0.1, 0.95)),
        )  # fmt: skip
        self.add(obj)
        return obj

    def zipper(self, x: float, y: float, yaw: float | None = None) -> SurfaceObject:
        from hardware.sim.surface import Zipper

        line = self.curve(x, y, float(self.rng.uniform(0.1, 0.2)), 0.005, yaw)
        return self.add(Zipper(id=self._id(), line=line))

    def thread(
        self, x: float, y: float, knot_mm: float | None = None, albedo: float = 0.05,
        label: str = "black thread",
    ) -> Strand:  # fmt: skip
        line = self.curve(x, y, float(self.rng.uniform(0.08, 0.2)), 0.02)
        if knot_mm is None:
            knot_mm = float(self.rng.choice([0.0, 1.0, 3.0]))
        knots = (
            ((line.length * float(self.rng.uniform(0.3, 0.7)), knot_mm / 1000),) if knot_mm else ()
        )
        return self._thread_strand(line, knots, albedo, label)

    def knotted_thread(self, x: float, y: float) -> Strand:
        """A black thread tied in knots of 1-3 mm every 15-30 mm, as the paper's operators laid
        knots out for anomaly detection; the ends stay knot-free for 10 mm."""
        line = self.curve(x, y, float(self.rng.uniform(0.08, 0.2)), 0.02)
        knots = []
        at = 0.01 + float(self.rng.uniform(0.0, 0.015))
        while at < line.length - 0.01:
            knots.append((at, float(self.rng.choice([1.0, 2.0, 3.0])) / 1000))
            at += float(self.rng.uniform(0.015, 0.03))
        return self._thread_strand(line, tuple(knots), 0.05, "knotted black thread")

    def _thread_strand(
        self, line: Polyline, knots: tuple[tuple[float, float], ...], albedo: float, label: str
    ) -> Strand:
        """A 1 mm thread along ``line`` with ``knots`` (arc length, knot size), laid out."""
        obj = Strand(
            id=self._id(), line=line, diameter=0.001, albedo=albedo, stiffness=K_THREAD,
            knots=knots, kind="thread", label=label,
        )  # fmt: skip
        self.add(obj)
        return obj

    def cable(self, x: float, y: float, s_shape: bool = True) -> Strand:
        a = float(self.rng.uniform(0, math.pi))
        c, s = math.cos(a), math.sin(a)
        length, amp = float(self.rng.uniform(0.1, 0.16)), float(self.rng.uniform(0.015, 0.03))
        t = np.linspace(-0.5, 0.5, 64)
        off = amp * np.sin(2 * np.pi * t) if s_shape else np.zeros_like(t)
        pts = np.stack([x + c * t * length - s * off, y + s * t * length + c * off], axis=1)
        obj = Strand(
            id=self._id(), line=Polyline(pts), diameter=0.002,
            albedo=float(self.rng.choice([0.08, 0.85])), stiffness=K_CABLE, kind="cable",
            label="2 mm S-shaped cable",
        )  # fmt: skip
        self.add(obj)
        return obj

    def foam(self, x: float, y: float) -> Foam:
        yaw = float(self.rng.uniform(0, math.pi))
        hu, hv = float(self.rng.uniform(0.025, 0.04)), float(self.rng.uniform(0.025, 0.04))
        nu, nv = self.rng.uniform(-0.4, 0.4, 2) * np.array([hu, hv])
        c, s = math.cos(yaw), math.sin(yaw)
        obj = Foam(
            id=self._id(), x0=x, y0=y, yaw=yaw, half_u=hu, half_v=hv, thickness=0.010,
            nut_x=x + c * nu - s * nv, nut_y=y + s * nu + c * nv,
            nut_yaw=float(self.rng.uniform(0, math.pi)), albedo=float(self.rng.uniform(0.5, 0.9)),
            pores=SinusoidSum.random(self.rng, 4, (0.0006, 0.002), 0.00004),
        )  # fmt: skip
        self.add(obj)
        return obj

    def ruffle(self, x: float, y: float) -> Fold:
        line = self.curve(x, y, float(self.rng.uniform(0.08, 0.16)), 0.01)
        obj = Fold(
            id=self._id(), line=line, height=float(self.rng.uniform(0.004, 0.008)),
            half_width=float(self.rng.uniform(0.01, 0.02)),
            fold_pitch=float(self.rng.uniform(0.006, 0.012)), kind="ruffle", label="ruffle",
        )  # fmt: skip
        self.add(obj)
        return obj

    def wrinkle(self, x: float, y: float) -> Fold:
        line = self.curve(x, y, float(self.rng.uniform(0.05, 0.15)), 0.02)
        obj = Fold(
            id=self._id(), line=line, height=float(self.rng.uniform(0.0015, 0.004)),
            half_width=float(self.rng.uniform(0.003, 0.008)),
        )  # fmt: skip
        self.add(obj)
        return obj

    def print_(self, x: float, y: float) -> Print:
        obj = Print(
            id=self._id(), x0=x, y0=y, yaw=float(self.rng.uniform(0, math.pi)),
            half_u=float(self.rng.uniform(0.02, 0.06)), half_v=float(self.rng.uniform(0.02, 0.06)),
            pattern=str(self.rng.choice(["stripes", "checks", "dots"])),
            period=float(self.rng.uniform(0.003, 0.01)), ink=float(self.rng.uniform(0.02, 0.3)),
        )  # fmt: skip
        self.add(obj)
        return obj

    def garment(self, x: float, y: float) -> FabricPatch:
        """A garment panel as it lies on the table: its cloth, one or two seams across it, and
        (half the time) a button placket or a zipper along one seam."""
        panel = self.fabric(x, y)
        panel.label = f"{panel.texture} garment"
        c, s = math.cos(panel.yaw), math.sin(panel.yaw)

        def at(u: float, v: float) -> tuple[float, float]:
            return x + c * u - s * v, y + s * u + c * v

        seams = []
        for _ in range(int(self.rng.integers(1, 3))):
            v = float(self.rng.uniform(-0.6, 0.6)) * panel.half_v
            sx, sy = at(0.0, v)
            seam = Seam(
                id=self._id(), line=self._across(sx, sy, panel.yaw, 1.6 * panel.half_u),
                ridge_height=float(self.rng.uniform(0.0007, 0.0013)),
                half_width=float(self.rng.uniform(0.0025, 0.004)),
                stitch_albedo=float(self.rng.uniform(0.1, 0.95)),
            )  # fmt: skip
            seams.append((self.add(seam), v))
        extra = float(self.rng.random())
        if extra < 0.3:  # a button placket beside the first seam
            _, v = seams[0]
            offset = 0.012 if v < 0 else -0.012
            n = max(2, int(1.4 * panel.half_u / 0.04))
            for k in range(n):
                u = (k - (n - 1) / 2) * 1.4 * panel.half_u / max(n - 1, 1)
                self.button(*at(u, v + offset), radius=float(self.rng.choice([0.005, 0.0065])))
        elif extra < 0.5:  # a zipper along the first seam
            _, v = seams[0]
            from hardware.sim.surface import Zipper

            line = self._across(*at(0.0, v), panel.yaw, 1.4 * panel.half_u)
            self.add(Zipper(id=self._id(), line=line))
        return panel

    def _across(self, x: float, y: float, yaw: float, length: float) -> Polyline:
        """A straight line of ``length`` through (x, y) along ``yaw``."""
        c, s = math.cos(yaw), math.sin(yaw)
        half = length / 2
        return Polyline(np.array([(x - c * half, y - s * half), (x + c * half, y + s * half)]))

    def black_thread(self, x: float, y: float) -> Strand:
        """Black thread on black cloth: felt clearly, hardly seen."""
        self.fabric(x, y, texture="weave", albedo=0.06, half=(0.05, 0.05), label="black cloth")
        return self.thread(x, y, knot_mm=0.0, albedo=0.045, label="black thread on black cloth")

    def place_below(self, kind: str, max_height: float, base: BaseCloth, tries: int = 30) -> None:
        """Lay out one object of ``kind`` where the surface then stays below ``max_height``
        (checked every millimetre over what it adds, stacks beneath included, with half a
        millimetre for the stitches and teeth between samples), as an operator keeps a layout
        under the rig's safe height; after ``tries`` positions it is left out."""
        limit = max_height - HEIGHT_CHECK_MARGIN_M
        for _ in range(tries):
            before = len(self.objects)
            self.kind(kind, *self.point())
            surface = Surface(self.size, base, self.objects)
            if all(_top(surface, o.bbox) < limit for o in self.objects[before:]):
                return
            del self.objects[before:]

    def kind(self, kind: str, x: float, y: float) -> SurfaceObject:
        factories: dict[str, Callable[[float, float], SurfaceObject]] = {
            "fabric": self.fabric, "towel": self.towel, "seam": self.seam, "button": self.button,
            "zipper": self.zipper, "thread": self.thread, "cable": self.cable, "foam": self.foam,
            "ruffle": self.ruffle, "wrinkle": self.wrinkle, "print": self.print_,
            "black_thread": self.black_thread, "garment": self.garment,
            "knotted_thread": self.knotted_thread,
        }  # fmt: skip
        return factories[kind](x, y)


def _base(
    rng: np.random.Generator, texture: str | None = None, albedo: float | None = None
) -> BaseCloth:
    tex = texture or str(rng.choice(["weave", "knit", "denim"]))
    (p0, p1), amp, _ = TEXTURE_PARAMS[tex]
    return BaseCloth(
        texture=tex, period=float(rng.uniform(p0, p1)), amplitude=amp, thickness=0.0008,
        albedo=float(rng.uniform(0.3, 0.7)) if albedo is None else albedo,
        undulation=SinusoidSum.random(rng, 3, (0.03, 0.1), 0.0003),
    )  # fmt: skip


HEIGHT_CHECK_MARGIN_M = 0.0005


def _top(surface: Surface, box: tuple[float, float, float, float], pitch: float = 0.001) -> float:
    """The surface's highest point over ``box``, sampled every ``pitch`` metres."""
    x0, y0, x1, y1 = box
    xs = np.arange(x0, x1 + pitch, pitch, dtype=np.float32)
    ys = np.arange(y0, y1 + pitch, pitch, dtype=np.float32)
    gx, gy = np.meshgrid(xs, ys)
    return float(surface.sample(gx.ravel(), gy.ravel(), (x0, y0, x1, y1)).height.max())


def _object_draw(scene: SceneConfig) -> Callable[[np.random.Generator], str]:
    """How the random preset picks each object's kind from the scene's rates."""
    rates = {k: v for k, v in scene.object_rates.items() if v > 0}
    if rates == DEFAULT_OBJECT_RATES:
        return lambda rng: str(rng.choice(RANDOM_KINDS))  # the historical draw, same layouts
    kinds = sorted(rates)
    weights = np.array([rates[k] for k in kinds], dtype=np.float64)
    p = weights / weights.sum()
    return lambda rng: str(rng.choice(kinds, p=p))


def scene_rng(preset: str, seed: int) -> np.random.Generator:
    """One generator per (preset, seed); crc32 keeps it stable across Python runs (no hash())."""
    return np.random.default_rng([zlib.crc32(preset.encode()), seed])


def build_surface(scene: SceneConfig) -> Surface:
    """The surface a scene config describes; identical for identical configs."""
    rng = scene_rng(scene.preset, scene.seed)
    size = scene.size_m
    b = _Builder(rng, size)
    c = size / 2
    preset = scene.preset
    if preset == "random":
        base = _base(rng)
        lo, hi = scene.min_objects, max(scene.min_objects, scene.max_objects)
        n = int(rng.integers(lo, hi + 1))
        draw = _object_draw(scene)
        for _ in range(n):
            kind = draw(rng)
            if scene.max_height_m is not None:
                b.place_below(kind, scene.max_height_m, base)
            else:
                x, y = b.point()
                b.kind(kind, x, y)
    elif preset in ("knot_3mm", "knot_1mm"):
        base = _base(rng, "weave")
        b.fabric(c, c, texture="weave", half=(0.12, 0.12), label="shirt fabric")
        b.thread(c, c, knot_mm=3.0 if preset == "knot_3mm" else 1.0)
    elif preset == "lump":
        base = _base(rng)
        b.foam(c, c)
    elif preset == "zipper_towels":
        base = _base(rng)
        b.towel(c - 0.06, c, yaw=0.0)
        b.towel(c + 0.06, c, yaw=0.0)
        b.zipper(c, c, yaw=math.pi / 2)
    elif preset == "dress_ruffle":
        base = _base(rng)
        b.fabric(c, c, texture="knit", half=(0.15, 0.15), label="dress fabric")
        b.ruffle(c, c)
    elif preset == "blouse_button":
        base = _base(rng)
        b.fabric(c, c, texture="weave", half=(0.15, 0.15), label="blouse fabric")
        for i, r in enumerate((0.0055, 0.0075, 0.0055)):
            b.button(c, c + (i - 1) * 0.05, radius=r)
    elif preset == "s_cable":
        base = _base(rng)
        b.cable(c, c, s_shape=True)
    elif preset in ("dress_seam", "shirt_seam"):
        base = _base(rng)
        tex = "knit" if preset == "dress_seam" else "weave"
        b.fabric(c, c, texture=tex, half=(0.15, 0.15), label=preset.replace("_", " "))
        b.seam(c, c, curved=preset == "dress_seam")
    elif preset == "towels":
        base = _base(rng)
        for _ in range(int(rng.integers(3, 6))):
            x, y = b.point(0.1)
            b.towel(x, y)
    else:  # pragma: no cover - SceneConfig validates the preset
        raise ValueError(f"unknown scene preset {preset!r}")
    kinds = sorted({o.label for o in b.objects})
    desc = f"{preset} seed {scene.seed}: {len(b.objects)} objects ({', '.join(kinds)})"
    return Surface(size_m=size, base=base, objects=b.objects, description=desc)


def round_surface(scene: SceneConfig | None, seed: int) -> Surface:
    """The surface a sim round laid out: the rig's recorded scene (or, for shards written before
    scenes were recorded, the default random one) with the round's seed."""
    base = scene or SceneConfig(preset="random", max_height_m=None)
    return build_surface(base.model_copy(update={"seed": seed}))


def single_object_surface(
    kind: str, seed: int, size: float = 0.2
) -> tuple[Surface, tuple[float, float]]:
    """A small surface with one object of ``kind`` near its centre, and a point on it to stamp.

    For the preview contact sheet and tests: every feature kind, one at a time.
    """
    rng = scene_rng(f"single:{kind}", seed)
    b = _Builder(rng, size)
    c = size / 2
    base = _base(rng)
    target = (c, c)
    if kind in ("weave", "knit", "terry", "denim"):
        b.fabric(c, c, texture=kind, half=(0.05, 0.05))
    elif kind in ("towel_edge", "towel_corner"):
        t = b.towel(c, c, yaw=0.0)
        cx, cy = t.corners()[0]
        target = (cx - 0.004, cy - 0.004) if kind == "towel_corner" else (cx - 0.002, c)
    elif kind in ("seam_straight", "seam_curved"):
        b.fabric(c, c, texture="weave", half=(0.06, 0.06))
        s = b.seam(c, c, curved=kind == "seam_curved")
        target = s.line.at(s.line.length / 2)
    elif kind in ("button_2", "button_4"):
        b.fabric(c, c, texture="weave", half=(0.05, 0.05))
        b.button(c, c, holes=int(kind[-1]), radius=0.0055)
    elif kind == "zipper":
        z = b.zipper(c, c)
        assert hasattr(z, "line")
        target = z.line.at(z.line.length / 2)
    elif kind in ("thread", "knot_1mm", "knot_3mm"):
        b.fabric(c, c, texture="weave", half=(0.06, 0.06), albedo=0.7)
        knot = {"thread": 0.0, "knot_1mm": 1.0, "knot_3mm": 3.0}[kind]
        th = b.thread(c, c, knot_mm=knot)
        target = th.line.at(th.knots[0][0]) if th.knots else th.line.at(th.line.length / 2)
    elif kind == "cable":
        cab = b.cable(c, c)
        target = cab.line.at(cab.line.length * 0.25)
    elif kind in ("foam", "nut"):
        f = b.foam(c, c)
        if kind == "nut":
            target = (f.nut_x, f.nut_y)
        else:  # foam away from the nut, still well inside the block
            u, _ = to_local(
                np.array([f.nut_x], np.float32), np.array([f.nut_y], np.float32), c, c, f.yaw
            )
            su = -1.0 if u[0] > 0 else 1.0
            target = (c + math.cos(f.yaw) * su * 0.015, c + math.sin(f.yaw) * su * 0.015)
    elif kind == "ruffle":
        b.fabric(c, c, texture="knit", half=(0.06, 0.06))
        r = b.ruffle(c, c)
        target = r.line.at(r.line.length / 2)
    elif kind == "wrinkle":
        b.fabric(c, c, texture="weave", half=(0.06, 0.06))
        w = b.wrinkle(c, c)
        target = w.line.at(w.line.length / 2)
    elif kind == "print":
        b.fabric(c, c, texture="weave", half=(0.06, 0.06), albedo=0.8)
        b.print_(c, c)
    elif kind == "black_thread":
        bt = b.black_thread(c, c)
        target = bt.line.at(bt.line.length / 2)
    else:
        raise ValueError(f"unknown feature kind {kind!r}")
    surf = Surface(size_m=size, base=base, objects=b.objects, description=f"single {kind}")
    return surf, target


FEATURE_KINDS: tuple[str, ...] = (
    "weave", "knit", "terry", "denim", "towel_edge", "towel_corner", "seam_straight",
    "seam_curved", "button_2", "button_4", "zipper", "thread", "knot_1mm", "knot_3mm", "cable",
    "foam", "nut", "ruffle", "wrinkle", "print", "black_thread",
)  # fmt: skip
