"""Sim only: the experimenter's :class:`~tasks.sliding.TaskSetup` for a trial, from the sim surface.

On a real rig the operator gives the setup (start, path, capture point, the feature to score
against) in a file; on the sim this module plays the operator, reading the layout from the sim
world's surface (``rig.capabilities.extras["sim_world"]``). Nothing here is seen by a policy:
runners get the setup and score with :class:`~hardware.base.GroundTruth` only.

Trials vary the start deterministically: every random choice comes from
``default_rng([SETUP_SALT, task, scene seed, trial])``, so trial ``i`` of a scene is always the
same slide and trials differ from each other.

Setups (paper V-A, "10 trials with varying start locations"):

- anomaly, a knot: the slide runs *along* the thread towards the knot (the thread is the normal
  texture, the knot the anomaly), starting 45-70 mm before it (the 40-reading window must fill
  first) from the end with more run-up, and continuing 30 mm past it.
- anomaly, the nut in foam: the pad must stay on the foam (12 mm of it over the table), which is
  too small for a straight 40 mm run-up, so the slide runs along one side of the foam's inner
  rectangle (inset by the pad's half-length plus the rounded edge), then turns towards the nut
  and continues 15 mm past it, inside the rectangle. Which side: the trial.
- search, a line (zipper, ruffle): across it at 30-70 % of its length, from a side chosen by
  the trial, 60-100 mm before it (crossing what lies between: towel edges and hems on
  zipper_towels), 40 mm past it. Search, buttons: along +-x through one of them (the trial
  picks which, and the side); every button is a target, the query shows "a button".
- follow, a line (cable, seam, zipper, thread, towel edge): start on it 15-30 mm from one end
  (the trial picks which), follow towards the other; the reference image is taken by the
  camera over the start point, its direction to follow the line's tangent there.
"""

from __future__ import annotations

import math
import zlib

import numpy as np

from hardware.registry import Rig
from hardware.sim.procedural import Polyline
from hardware.sim.surface import Feature
from hardware.sim.world import SimWorld
from tasks.errors import TaskError
from tasks.results import TaskName
from tasks.sliding import CameraShot, FeatureRef, Point, TaskSetup

SETUP_SALT = 0x5E7
PAD_HALF_LONG_M = 0.008  # half the tactile view's long side (16 mm)
ANOMALY_KINDS = ("knot", "nut")
SEARCH_KINDS = ("zipper", "ruffle", "button")
FOLLOW_KINDS = ("cable", "seam", "zipper", "thread", "towel_edge")


def sim_world(rig: Rig) -> SimWorld:
    world = rig.capabilities.extras.get("sim_world")
    if not isinstance(world, SimWorld):
        raise TaskError(
            "this rig has no simulated surface to plan a trial from; give the setup in a file "
            "(ssvtp task ... --setup FILE)"
        )
    return world


def sim_setup(task: TaskName, rig: Rig, trial: int = 0) -> TaskSetup:
    """The setup of trial ``trial`` of ``task`` on the rig's sim scene."""
    if trial < 0:
        raise TaskError(f"trial must be >= 0, got {trial}")
    world = sim_world(rig)
    features = world.surface.features
    seed = world.scene.seed
    rng = np.random.default_rng([SETUP_SALT, zlib.crc32(task.encode()), seed, trial])
    preset = world.scene.preset
    if task == "anomaly":
        return _anomaly(features, rng, trial, preset)
    if task == "search":
        return _search(features, rng, trial, preset, world.surface.size_m)
    if task == "follow":
        return _follow(features, rng, trial, preset)
    raise TaskError(f"{task} is not a sliding task; sim setups exist for anomaly, search, follow")


# --- ground truth as the setup carries it -----------------------------------------------------


def feature_ref(feature: Feature, with_label: bool = False) -> FeatureRef:
    """A setup's reference to a sim feature, with its line and outline for scoring and figures."""
    line: list[Point] = []
    outline: list[Point] = []
    if feature.polyline is not None:
        line = [(float(x), float(y)) for x, y in feature.polyline.points]
        outline = _band(feature.polyline, feature.radius)
    elif feature.half_size is not None:
        hu, hv = feature.half_size
        c, s = math.cos(feature.yaw), math.sin(feature.yaw)
        for su, sv in ((1, 1), (-1, 1), (-1, -1), (1, -1)):
            u, v = su * hu, sv * hv
            outline.append((feature.x + c * u - s * v, feature.y + s * u + c * v))
    else:
        outline = [
            (
                feature.x + feature.radius * math.cos(a),
                feature.y + feature.radius * math.sin(a),
            )
            for a in np.linspace(0, 2 * math.pi, 24, endpoint=False)
        ]
    return FeatureRef(
        object_id=feature.id,
        kind=feature.kind,
        label=feature.label if with_label else None,
        line=line,
        outline=outline,
    )


def _band(line: Polyline, half_width: float) -> list[Point]:
    """A closed polygon half_width either side of a centreline (for drawing)."""
    p = line.points
    d = np.gradient(p, axis=0)
    n = np.stack([-d[:, 1], d[:, 0]], axis=1)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    left = p + half_width * n
    right = p - half_width * n
    ring = np.concatenate([left, right[::-1]])
    return [(float(x), float(y)) for x, y in ring]


def _pick(features: list[Feature], kinds: tuple[str, ...], task: str, preset: str) -> Feature:
    for kind in kinds:
        found = [f for f in features if f.kind == kind]
        if found:
            return found[0]
    raise TaskError(
        f"scene {preset!r} has nothing to {task} ({', '.join(kinds)}); "
        f"try another --scene or give a setup file"
    )


def _resample(line: Polyline, s0: float, s1: float, step: float = 0.002) -> list[Point]:
    """Points along ``line`` from arc length s0 to s1 (either direction), ``step`` apart."""
    n = max(1, math.ceil(abs(s1 - s0) / step))
    return [line.at(float(s)) for s in np.linspace(s0, s1, n + 1)]


def _tangent(line: Polyline, s: float, forward: bool) -> float:
    a = line.at(max(0.0, s - 0.002))
    b = line.at(min(line.length, s + 0.002))
    angle = math.atan2(b[1] - a[1], b[0] - a[0])
    return angle if forward else angle + math.pi


def _nearest_arc(line: Polyline, x: float, y: float) -> float:
    d, arc, _ = line.distance(np.array([x], np.float32), np.array([y], np.float32), 1.0)
    return float(arc[0]) if math.isfinite(float(d[0])) else 0.0


# --- anomaly ----------------------------------------------------------------------------------


def _anomaly(
    features: list[Feature], rng: np.random.Generator, trial: int, preset: str
) -> TaskSetup:
    target = _pick(features, ANOMALY_KINDS, "detect", preset)
    if target.kind == "knot":
        strand = next((f for f in features if f.id == target.id and f.polyline is not None), None)
        if strand is None or strand.polyline is None:
            raise TaskError(f"the knot in {preset!r} lies on no strand to slide along")
        line = strand.polyline
        s_knot = _nearest_arc(line, target.x, target.y)
        ahead, behind = s_knot, line.length - s_knot  # run-up from the start / from the end
        forward = ahead >= behind
        available = (ahead if forward else behind) - PAD_HALF_LONG_M
        run_up = min(available, float(rng.uniform(0.045, 0.070)))
        if run_up <= 0.01:
            raise TaskError(f"the knot in {preset!r} is too close to the thread's ends to slide to")
        sign = 1.0 if forward else -1.0
        s0 = s_knot - sign * run_up
        s1 = float(np.clip(s_knot + sign * 0.030, 0.0, line.length))
        points = _resample(line, s0, s1)
        return TaskSetup(
            task="anomaly", trial=trial, start=points[0], yaw=_tangent(line, s0, forward),
            path=points[1:], targets=[feature_ref(target)],
            note=f"along the thread, {run_up * 1000:.0f} mm before the knot",
        )  # fmt: skip
    return _nut_in_foam(features, target, rng, trial, preset)


def _nut_in_foam(
    features: list[Feature], nut: Feature, rng: np.random.Generator, trial: int, preset: str
) -> TaskSetup:
    foam = next((f for f in features if f.id == nut.id and f.half_size is not None), None)
    if foam is None or foam.half_size is None:
        raise TaskError(f"the nut in {preset!r} lies in no foam block")
    inset = PAD_HALF_LONG_M + 0.003 + 0.001  # the pad's half-length, the rounded edge, a margin
    a, b = foam.half_size[0] - inset, foam.half_size[1] - inset
    if a <= 0.002 or b <= 0.002:
        raise TaskError(f"the foam in {preset!r} is too small to slide on")
    c, s = math.cos(foam.yaw), math.sin(foam.yaw)

    def world(u: float, v: float) -> Point:
        return (foam.x + c * u - s * v, foam.y + s * u + c * v)

    corners = [(a, b), (-a, b), (-a, -b), (a, -b)]
    k = trial % 4
    (u0, v0), (u1, v1) = corners[k], corners[(k + 1) % 4]
    jitter = float(rng.uniform(0.0, 0.3))  # start part-way along the first side
    u0, v0 = u0 + (u1 - u0) * jitter, v0 + (v1 - v0) * jitter
    nu = c * (nut.x - foam.x) + s * (nut.y - foam.y)
    nv = -s * (nut.x - foam.x) + c * (nut.y - foam.y)
    du, dv = nu - u1, nv - v1
    norm = math.hypot(du, dv) or 1.0
    over = 0.015
    eu, ev = nu + du / norm * over, nv + dv / norm * over
    eu, ev = float(np.clip(eu, -a, a)), float(np.clip(ev, -b, b))
    start = world(u0, v0)
    path = [world(u1, v1), world(nu, nv), world(eu, ev)]
    yaw = math.atan2(path[0][1] - start[1], path[0][0] - start[0])
    return TaskSetup(
        task="anomaly", trial=trial, start=start, yaw=yaw,
        path=path, targets=[feature_ref(nut)],
        note="along a side of the foam, then across the hidden nut",
    )  # fmt: skip


# --- search -----------------------------------------------------------------------------------


def _search(
    features: list[Feature], rng: np.random.Generator, trial: int, preset: str, size: float
) -> TaskSetup:
    target = _pick(features, SEARCH_KINDS, "search for", preset)
    side = 1.0 if trial % 2 == 0 else -1.0
    run_up = float(rng.uniform(0.060, 0.100))
    past = 0.040
    if target.polyline is not None:
        line = target.polyline
        s = float(rng.uniform(0.3, 0.7)) * line.length
        px, py = line.at(s)
        normal = _tangent(line, s, True) + math.pi / 2
        heading = normal if side > 0 else normal + math.pi
        targets = [feature_ref(target)]
        shot = CameraShot(x=px, y=py, yaw=0.0)
    else:
        candidates = [f for f in features if f.kind == target.kind]
        chosen = candidates[trial // 2 % len(candidates)]
        px, py = chosen.x, chosen.y
        heading = 0.0 if side > 0 else math.pi
        targets = [feature_ref(f) for f in candidates]
        shot = CameraShot(x=px, y=py, yaw=0.0)
    hx, hy = math.cos(heading), math.sin(heading)
    margin = PAD_HALF_LONG_M + 0.005
    run_up = min(run_up, _room(px, py, -hx, -hy, size, margin))
    past = min(past, _room(px, py, hx, hy, size, margin))
    start = (px - hx * run_up, py - hy * run_up)
    end = (px + hx * past, py + hy * past)
    return TaskSetup(
        task="search", trial=trial, start=start, yaw=heading, path=[end], shot=shot,
        targets=targets, note=f"{run_up * 1000:.0f} mm before the {target.kind}",
    )  # fmt: skip


def _room(x: float, y: float, dx: float, dy: float, size: float, margin: float) -> float:
    """How far from (x, y) along (dx, dy) the pad stays ``margin`` inside the surface."""
    best = math.inf
    for p, d in ((x, dx), (y, dy)):
        if d > 1e-9:
            best = min(best, (size - margin - p) / d)
        elif d < -1e-9:
            best = min(best, (p - margin) / -d)
    return max(0.0, best)


# --- follow -----------------------------------------------------------------------------------


def _follow(
    features: list[Feature], rng: np.random.Generator, trial: int, preset: str
) -> TaskSetup:
    target = _pick(features, FOLLOW_KINDS, "follow", preset)
    line = target.polyline
    if line is None:  # pragma: no cover - FOLLOW_KINDS all have centrelines
        raise TaskError(f"the {target.kind} in {preset!r} has no centreline")
    forward = trial % 2 == 0
    offset = float(rng.uniform(0.015, 0.030))
    s0 = offset if forward else line.length - offset
    start = line.at(s0)
    direction = _tangent(line, s0, forward)
    remaining = line.length - offset
    ref = feature_ref(target)
    if not forward:  # the setup's line runs the way the sensor is to follow it
        ref = ref.model_copy(update={"line": ref.line[::-1]})
    yaw = 0.0
    return TaskSetup(
        task="follow", trial=trial, start=start, yaw=yaw,
        shot=CameraShot(x=start[0], y=start[1], yaw=yaw, direction=direction - yaw),
        targets=[ref], max_distance_m=1.5 * remaining,
        note=f"{offset * 1000:.0f} mm from one end of the {target.kind}, towards the other",
    )  # fmt: skip
