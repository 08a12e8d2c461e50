"""Contact localisation (paper IV-E, "Contact Localizer"): where in a top-down image of the whole
workspace was this tactile reading taken?

The visual map is a stitched overview (:mod:`tasks.overview`). A grid of patch centres at
``stride_m`` covers the region; each patch is the 16 mm tactile-sized square around its centre,
cut from the overview at its own scale and brought to the encoder's input the way validation
views are (:meth:`Perception.vision_view`), at ``rotations`` turns (the encoders were trained
rotation-invariant, but the authors' code still took the best of several rotations and so does
this). :func:`tasks.primitives.localization_heatmap` turns the cosines into a distribution.

Scoring (ours; the paper shows heatmaps only). A patch *covers* the true touch when its centre
lies within ``hit_radius_m`` of the true contact centre: half the 16 mm footprint (8 mm), or
half a grid diagonal if the stride is so coarse that no patch centre could be that close. At a
1 cm stride the nearest patch centre is at most 7.1 mm away, so a perfect localiser always hits.
The query's *rank* is the rank (1 = most probable) of the best covering patch: top-1 hit is
rank 1, top-5 hit rank <= 5. The error is the distance from the argmax patch's centre to the
true touch. ``chance_top1`` is the share of patches that cover the touch: what a uniform guess
scores, since many places look and feel alike (fabric interiors).

Speed: the patch embeddings are made once per overview and shared by every query on it. Two
ways (``patches=``): ``"dense"`` (default) runs the vision trunk once per rotation over the
whole overview and pools each window's cells (:mod:`tasks.dense_patches`: the windows'
embeddings up to what the zero padding at a window's border changes, measured in
BENCHMARKS.md); ``"exact"`` cuts each of the H x W x R windows (10 000 for the 50 cm workspace
at 1 cm and 4 rotations) and embeds them one by one in batches (:mod:`tasks.vision_batch`),
exactly as the encoder was trained. Rotation counts other than 1, 2 or 4, and networks the
dense path cannot split, always take the exact path.
"""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, Field

from dataset.augment import prescale
from hardware.errors import ContactNotFoundError
from hardware.registry import Rig
from hardware.sim.world import SimWorld
from tasks.dense_patches import dense_patch_embeddings, quarter_turns, split_encoder
from tasks.errors import TaskError
from tasks.overview import Overview, Region, capture_rig_overview
from tasks.perception import Perception, trial_background
from tasks.primitives import localization_heatmap
from tasks.results import TaskResult
from tasks.scene import EVAL_SEED_BASE, even_shares, make_scene_rig
from tasks.touch import Touch, press
from tasks.vision_batch import embed_vision_fast

U8 = npt.NDArray[np.uint8]
F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
PatchMethod = Literal["dense", "exact"]

QUERY_SALT = 0x10CA
FEATURE_SHARE = 0.75  # queries on a feature of the scene; the rest anywhere on the region
QUERY_MARGIN_M = 0.012  # queries keep the whole footprint inside the mapped region
MAX_PRESS_TRIES = 20
# The paper's figure scenes (dress seam, elastic band / ruffle, blouse buttons) and the zipper
# of its method figure, plus a cable: different kinds of feature at the same time.
LOCALIZE_PRESETS: tuple[str, ...] = (
    "dress_seam",
    "dress_ruffle",
    "blouse_button",
    "zipper_towels",
    "s_cable",
)


# --- the map ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class LocalizationMap:
    """Probabilities over a north-up grid of patches (row 0 northmost, as the overview)."""

    probs: F32  # (H, W), sums to 1
    similarity: F32  # (H, W), best-rotation cosine of each patch with the tactile embedding
    centres: F64  # (H, W, 2), patch centres (x, y) in workspace metres
    stride_m: float
    rotations: int
    region: Region
    embed_s: float = 0.0  # computer time of cutting and embedding the patches
    method: PatchMethod = "exact"  # how the patch embeddings were made

    @property
    def shape(self) -> tuple[int, int]:
        h, w = self.probs.shape
        return int(h), int(w)

    def argmax(self) -> tuple[float, float]:
        """World (x, y) of the most probable patch."""
        (x, y, _), *_ = self.top(1)
        return x, y

    def top(self, k: int = 5) -> list[tuple[float, float, float]]:
        """The k most probable patches as (x, y, probability), best first."""
        flat = self.probs.ravel()
        k = min(k, flat.size)
        order = np.argsort(-flat, kind="stable")[:k]
        cx, cy = self.centres[..., 0].ravel(), self.centres[..., 1].ravel()
        return [(float(cx[i]), float(cy[i]), float(flat[i])) for i in order]


def patch_grid(region: Region, stride_m: float) -> F64:
    """(H, W, 2) centres at ``stride_m`` covering ``region``, centred on it, north row first.

    H = floor(height / stride) and W = floor(width / stride) (at least 1): each patch owns a
    stride x stride cell of the region.
    """
    if stride_m <= 0:
        raise ValueError(f"stride must be positive, got {stride_m}")
    x0, x1, y0, y1 = region
    nx = max(1, math.floor((x1 - x0) / stride_m + 1e-6))
    ny = max(1, math.floor((y1 - y0) / stride_m + 1e-6))
    mx, my = (x0 + x1) / 2, (y0 + y1) / 2
    xs = mx + (np.arange(nx) - (nx - 1) / 2) * stride_m
    ys = my + ((ny - 1) / 2 - np.arange(ny)) * stride_m
    grid: F64 = np.stack(np.meshgrid(xs, ys, indexing="xy"), axis=-1).astype(np.float64)
    return grid


def network_scale(perception: Perception, overview: Overview) -> Overview:
    """The overview brought to the network's scale once (area averaging, as training views)."""
    image, mm = prescale(overview.image, overview.mm_per_px, perception.config)
    return replace(overview, image=image, mm_per_px=mm)


def patch_views(
    perception: Perception, overview: Overview, centres: F64, rotations: int
) -> tuple[U8, Overview]:
    """(H * W * R, S, S) encoder inputs: each patch at R evenly spaced turns, patch-major.

    The overview is first brought to the network's scale once (area averaging, as the training
    views are), then each patch is cut with room for any rotation and warped like a validation
    view (quarter turns as exact rotations of the upright view: the same pixels the warp gives,
    without the warp). Returns the views and the rescaled overview they were cut from.
    """
    scaled = network_scale(perception, overview)
    mm = scaled.mm_per_px
    side_m = perception.field_mm / 1000.0 * math.sqrt(2.0) + 4 * scaled.pitch_m
    angles = [360.0 * r / rotations for r in range(rotations)]
    size = perception.config.size
    flat = centres.reshape(-1, 2)
    out = np.empty((len(flat) * rotations, size, size), np.uint8)
    i = 0
    for x, y in flat:
        crop = scaled.crop(float(x), float(y), side_m)
        upright = perception.vision_view(crop, mm, 0.0)
        for angle in angles:
            if angle % 90.0 == 0.0:  # a quarter turn of the upright view is exact (tested)
                out[i] = np.rot90(upright, round(angle / 90.0))
            else:
                out[i] = perception.vision_view(crop, mm, angle)
            i += 1
    return out, scaled


def localization_map(
    perception: Perception,
    overview: Overview,
    tactile_image: U8,
    tactile_mm_per_px: float,
    stride_m: float = 0.01,
    rotations: int = 4,
    temperature: float = 0.1,
    region: Region | None = None,
    patches: F32 | None = None,
    method: PatchMethod = "dense",
    bfloat16: bool = False,
    background: U8 | None = None,
) -> LocalizationMap:
    """The (H, W) distribution of where ``tactile_image`` was taken, over patches of ``region``
    (default: the overview's region less half a footprint on every side, so every patch lies
    inside the image). ``background``: the sensor's no-contact frame, for checkpoints that take
    contact images.

    ``patches``: the (H, W, R, d) output of :func:`embed_patches` for this overview, region,
    stride and rotation count, so several queries on one overview embed its patches once.
    ``method`` and ``bfloat16``: how to make them when not given (:func:`embed_patches`).
    """
    if rotations < 1:
        raise ValueError(f"rotations must be >= 1, got {rotations}")
    region = region or inner_region(perception, overview)
    centres = patch_grid(region, stride_m)
    h, w = centres.shape[:2]
    started = time.perf_counter()
    if patches is None:
        patches, method = embed_patches(perception, overview, centres, rotations, method, bfloat16)
    elif patches.shape[:3] != (h, w, rotations):
        raise ValueError(f"patches {patches.shape[:3]} do not match the grid {(h, w, rotations)}")
    embed_s = time.perf_counter() - started
    touch = perception.embed_tactile(tactile_image, tactile_mm_per_px, background)
    probs = localization_heatmap(touch, patches, temperature)
    similarity = (patches.reshape(h, w, rotations, -1) @ touch).max(axis=2).astype(np.float32)
    return LocalizationMap(probs, similarity, centres, stride_m, rotations, region, embed_s, method)


def inner_region(perception: Perception, overview: Overview) -> Region:
    """The overview's region less half a footprint on every side: patches inside the image."""
    half = perception.field_mm / 2000.0
    x0, x1, y0, y1 = overview.region
    return (x0 + half, x1 - half, y0 + half, y1 - half)


def embed_patches(
    perception: Perception,
    overview: Overview,
    centres: F64,
    rotations: int,
    method: PatchMethod = "dense",
    bfloat16: bool = False,
) -> tuple[F32, PatchMethod]:
    """(H, W, R, d) vision embeddings of every patch at every rotation, and the method that
    made them: ``"dense"`` where the rotation count, the network and the overview's scale (no
    finer than the network's, which it is brought to) allow it (module doc), else ``"exact"``.
    ``bfloat16``: the dense trunk in bfloat16 (for CPUs with bf16 units)."""
    split = split_encoder(perception) if method == "dense" else None
    scaled = network_scale(perception, overview)
    at_scale = math.isclose(
        perception.field_mm / scaled.mm_per_px, perception.config.size, rel_tol=1e-3
    )
    if split is not None and at_scale and quarter_turns(rotations) is not None:
        dense = dense_patch_embeddings(perception, scaled, centres, rotations, split, bfloat16)
        return dense, "dense"
    h, w = centres.shape[:2]
    views, _ = patch_views(perception, overview, centres, rotations)
    emb = embed_vision_fast(perception, views)
    out: F32 = emb.reshape(h, w, rotations, -1)
    return out, "exact"


# --- scoring ----------------------------------------------------------------------------------


def hit_radius_m(field_m: float, stride_m: float) -> float:
    """Half the footprint, or half a grid diagonal if the grid is coarser than that."""
    return max(field_m / 2.0, stride_m * math.sqrt(2.0) / 2.0)


class QueryScore(BaseModel):
    """One tactile query scored against the true touch."""

    true_xy: tuple[float, float]
    argmax_xy: tuple[float, float]
    error_cm: float
    rank: int = Field(description="rank of the best patch covering the touch (1 = argmax)")
    top1: bool
    top5: bool
    chance_top1: float = Field(description="share of patches covering the touch")
    peak_prob: float
    label: str = ""  # what was touched (ground truth), for the report


def score_query(
    lmap: LocalizationMap, true_xy: tuple[float, float], field_m: float, label: str = ""
) -> QueryScore:
    """Rank, hits and error of one map against the true contact centre (see the module doc)."""
    radius = hit_radius_m(field_m, lmap.stride_m)
    d = np.hypot(lmap.centres[..., 0] - true_xy[0], lmap.centres[..., 1] - true_xy[1])
    covering = d <= radius + 1e-9
    flat = lmap.probs.ravel()
    order = np.argsort(-flat, kind="stable")
    ranks = np.empty(flat.size, np.int64)
    ranks[order] = np.arange(1, flat.size + 1)
    cover_ranks = ranks[covering.ravel()]
    rank = int(cover_ranks.min()) if cover_ranks.size else flat.size + 1
    ax, ay = lmap.argmax()
    return QueryScore(
        true_xy=(float(true_xy[0]), float(true_xy[1])),
        argmax_xy=(ax, ay),
        error_cm=math.hypot(ax - true_xy[0], ay - true_xy[1]) * 100.0,
        rank=rank,
        top1=rank == 1,
        top5=rank <= 5,
        chance_top1=float(covering.mean()),
        peak_prob=float(flat[order[0]]),
        label=label,
    )


# --- the figure -------------------------------------------------------------------------------

ORANGE_BGR = (0, 140, 255)
CYAN_BGR = (255, 255, 0)
GAMMA = 1.6


def heatmap_figure(
    overview: Overview,
    lmap: LocalizationMap,
    touch: tuple[float, float, float] | None = None,
    footprint_m: tuple[float, float] = (0.012, 0.016),
    max_side: int = 1000,
) -> U8:
    """The paper's composite (BGR): the heatmap scaled to [0, 1], gamma 1.6 (h ** 1.6, which
    keeps the peaks and darkens the near-uniform rest), multiplied into the value channel of the
    overview (hue and saturation from a colour map, for clarity); an orange box is the true
    touch (x, y, yaw) with the tactile footprint (width along tool x, height along tool y), a
    cyan cross the argmax."""
    probs = lmap.probs.astype(np.float64)
    lo, hi = float(probs.min()), float(probs.max())
    heat = (probs - lo) / (hi - lo) if hi > lo else np.ones_like(probs)
    heat = heat**GAMMA
    # the grid's cells in overview pixels (each patch owns a stride x stride cell)
    h, w = lmap.shape
    half = lmap.stride_m / 2
    top_left = overview.to_pixel(
        float(lmap.centres[0, 0, 0]) - half, float(lmap.centres[0, 0, 1]) + half
    )
    c0, r0 = round(top_left[0] + 0.5), round(top_left[1] + 0.5)
    cell = lmap.stride_m / overview.pitch_m
    cw, ch = max(1, round(w * cell)), max(1, round(h * cell))
    full = np.zeros(overview.image.shape, np.float32)
    up = cv2.resize(heat.astype(np.float32), (cw, ch), interpolation=cv2.INTER_LINEAR)
    rows, cols = overview.image.shape
    rs, cs = slice(max(0, r0), min(rows, r0 + ch)), slice(max(0, c0), min(cols, c0 + cw))
    full[rs, cs] = up[rs.start - r0 : rs.stop - r0, cs.start - c0 : cs.stop - c0]
    colour = cv2.applyColorMap(np.clip(full * 255.0 + 0.5, 0, 255).astype(np.uint8), 2)  # JET
    hsv = cv2.cvtColor(colour, cv2.COLOR_BGR2HSV)
    hsv[..., 2] = np.clip(overview.image.astype(np.float32) * full + 0.5, 0, 255).astype(np.uint8)
    out = cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)
    scale = min(1.0, max_side / max(rows, cols))
    if scale < 1.0:
        out = cv2.resize(out, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    thickness = max(1, round(2 * max(1.0, 1 / scale) * scale))
    if touch is not None:
        tx, ty, yaw = touch
        col, row = overview.to_pixel(tx, ty)
        box = (
            ((col + 0.5) * scale - 0.5, (row + 0.5) * scale - 0.5),
            (footprint_m[0] / overview.pitch_m * scale, footprint_m[1] / overview.pitch_m * scale),
            -math.degrees(yaw),  # world yaw turns counter-clockwise on a north-up image
        )
        corners = np.rint(cv2.boxPoints(box)).astype(np.int32)
        cv2.polylines(out, [corners], True, ORANGE_BGR, thickness, cv2.LINE_AA)
    ax, ay = lmap.argmax()
    col, row = overview.to_pixel(ax, ay)
    centre = (round((col + 0.5) * scale - 0.5), round((row + 0.5) * scale - 0.5))
    marker = max(6, round(cell * scale / 2))
    cv2.drawMarker(out, centre, CYAN_BGR, cv2.MARKER_CROSS, marker, thickness)
    return np.asarray(out, dtype=np.uint8)


# --- the task on a rig ------------------------------------------------------------------------


def surface_region(rig: Rig) -> Region:
    """The surface the scene lies on (the sim's square; a real rig's is the same 0.5 m)."""
    size = rig.config.sim.scene.size_m
    return (0.0, size, 0.0, size)


def _inside(x: float, y: float, region: Region, margin: float) -> bool:
    x0, x1, y0, y1 = region
    return x0 + margin <= x <= x1 - margin and y0 + margin <= y <= y1 - margin


def _point_on_feature(
    world: SimWorld, rng: np.random.Generator, region: Region
) -> tuple[float, float, str] | None:
    """A point on a visible feature of the scene that lies in ``region`` (None: none found)."""
    feats = [f for f in world.surface.features if not f.hidden]
    for _ in range(50):
        if not feats:
            return None
        f = feats[int(rng.integers(len(feats)))]
        if f.polyline is not None:
            x, y = f.polyline.at(float(rng.uniform(0.0, f.polyline.length)))
        elif f.half_size is not None:
            u = float(rng.uniform(-f.half_size[0], f.half_size[0]))
            v = float(rng.uniform(-f.half_size[1], f.half_size[1]))
            c, s = math.cos(f.yaw), math.sin(f.yaw)
            x, y = f.x + c * u - s * v, f.y + s * u + c * v
        else:
            r, a = f.radius * 0.5 * math.sqrt(float(rng.random())), float(rng.uniform(0, 6.283))
            x, y = f.x + r * math.cos(a), f.y + r * math.sin(a)
        if _inside(x, y, region, QUERY_MARGIN_M):
            return float(x), float(y), f"{f.kind}: {f.label}"
    return None


def query_points(rig: Rig, region: Region, seed: int) -> Callable[[], tuple[float, float, str]]:
    """A deterministic stream (from ``seed``) of query points: on the sim, three in four on a
    visible feature of the scene, the rest anywhere in the region; a real rig draws anywhere."""
    rng = np.random.default_rng([QUERY_SALT, seed])
    world = rig.capabilities.extras.get("sim_world")
    x0, x1, y0, y1 = region
    m = QUERY_MARGIN_M

    def draw() -> tuple[float, float, str]:
        if isinstance(world, SimWorld) and rng.random() < FEATURE_SHARE:
            found = _point_on_feature(world, rng, region)
            if found is not None:
                return found
        return float(rng.uniform(x0 + m, x1 - m)), float(rng.uniform(y0 + m, y1 - m)), "anywhere"

    return draw


def _touch_label(rig: Rig, touch: Touch, fallback: str) -> str:
    truth = rig.capabilities.ground_truth
    if truth is None:
        return fallback
    width, height = touch.tactile.image.shape[1], touch.tactile.image.shape[0]
    mm = touch.tactile.mm_per_px / 1000.0
    hits = truth.features_under(touch.pose, width * mm, height * mm)
    hits = sorted(hits, key=lambda h: -h.overlap)
    return ", ".join(f"{h.kind} {h.overlap:.2f}" for h in hits[:3]) or fallback


def _press_query(
    rig: Rig, draw: Callable[[], tuple[float, float, str]], rng: np.random.Generator
) -> tuple[Touch, str]:
    for _ in range(MAX_PRESS_TRIES):
        x, y, label = draw()
        yaw = float(rng.uniform(0.0, math.pi / 4))  # the collector's yaw range
        try:
            touch = press(rig, x, y, yaw)
        except ContactNotFoundError:
            continue
        return touch, _touch_label(rig, touch, label)
    raise TaskError(f"no pressable query point in {MAX_PRESS_TRIES} tries")


def run_localize(
    perception: Perception,
    rig: Rig,
    seed: int,
    out_dir: Path | None = None,
    queries: int = 1,
    region: Region | None = None,
    stride_m: float = 0.01,
    rotations: int = 4,
    temperature: float = 0.1,
    overview_mm_per_px: float | None = None,
    figures: int = 3,
    method: PatchMethod = "dense",
) -> TaskResult:
    """Capture the overview of ``region`` (default: the whole surface), press the tactile sensor
    at ``queries`` points chosen from ``seed``, localise each and score it (module doc).

    The overview is captured half a footprint beyond the region so every patch is real image,
    at the network's own scale by default (16 mm over the input side, but never finer than the
    camera's). Writes ``localize_{seed}_{i}.png`` heatmaps for the first ``figures`` queries
    into ``out_dir``. ``method``: how the patch embeddings are made (module doc).
    """
    if queries < 1:
        raise TaskError(f"queries must be >= 1, got {queries}")
    region = region or surface_region(rig)
    connected_here = not rig.arm.is_connected
    if connected_here:
        rig.connect()
    try:
        started_ns = rig.arm.now_ns()
        half = perception.field_mm / 2000.0
        x0, x1, y0, y1 = region
        mm = overview_mm_per_px or max(0.125, perception.field_mm / perception.config.size)
        overview = capture_rig_overview(rig, (x0 - half, x1 + half, y0 - half, y1 + half), mm)
        draw = query_points(rig, region, seed)
        rng = np.random.default_rng([QUERY_SALT, seed, 1])
        x_mid, y_mid = (x0 + x1) / 2, (y0 + y1) / 2
        background = trial_background(perception, rig, (x_mid, y_mid), 0.0)
        scores: list[QueryScore] = []
        figure_paths: list[str] = []
        trajectory: list[tuple[float, float]] = []
        started = time.perf_counter()
        centres = patch_grid(region, stride_m)
        patches, method = embed_patches(perception, overview, centres, rotations, method)
        embed_s = time.perf_counter() - started
        for i in range(queries):
            touch, label = _press_query(rig, draw, rng)
            trajectory.append((touch.pose.x, touch.pose.y))
            lmap = localization_map(
                perception,
                overview,
                touch.tactile.image,
                touch.tactile.mm_per_px,
                stride_m,
                rotations,
                temperature,
                region,
                patches,
                method,
                background=background,
            )
            field_m = perception.field_mm / 1000.0
            scores.append(score_query(lmap, (touch.pose.x, touch.pose.y), field_m, label))
            if out_dir is not None and i < figures:
                out_dir.mkdir(parents=True, exist_ok=True)
                rows, cols = touch.tactile.image.shape[:2]
                tmm = touch.tactile.mm_per_px / 1000.0
                fig = heatmap_figure(
                    overview, lmap, (touch.pose.x, touch.pose.y, touch.pose.yaw),
                    (cols * tmm, rows * tmm),
                )  # fmt: skip
                path = out_dir / f"localize_{seed}_{i}.png"
                cv2.imwrite(str(path), fig)
                figure_paths.append(str(path))
        duration_s = (rig.arm.now_ns() - started_ns) / 1e9
    finally:
        if connected_here:
            rig.disconnect()
    summary = summarize(scores)
    return TaskResult(
        task="localize",
        method="ssvtp",
        preset=rig.config.sim.scene.preset if rig.config.is_sim else "real",
        seed=seed,
        success=scores[0].top1 if queries == 1 else None,
        score=summary["median_error_cm"],
        stopped_at=scores[0].argmax_xy,
        trajectory=trajectory,
        readings=queries,
        duration_s=duration_s,
        thresholds={
            "hit_radius_m": hit_radius_m(perception.field_mm / 1000.0, stride_m),
            "temperature": temperature,
            "stride_m": stride_m,
            "rotations": float(rotations),
        },
        details={
            **summary,
            "queries": [s.model_dump() for s in scores],
            "map_shape": list(patch_grid(region, stride_m).shape[:2]),
            "region": list(region),
            "overview": {
                "mm_per_px": overview.mm_per_px,
                "tiles": overview.tiles,
                "robot_s": overview.robot_s,
                "wall_s": overview.wall_s,
            },
            "embed_s": embed_s,
            "patch_method": method,
            "figures": figure_paths,
        },
        figure=figure_paths[0] if figure_paths else None,
    )


def summarize(scores: Sequence[QueryScore]) -> dict[str, Any]:
    """Top-1 / top-5 hit rates, median error (cm) and the chance top-1 rate of some queries."""
    if not scores:
        return {"n": 0, "top1": None, "top5": None, "median_error_cm": None, "chance_top1": None}
    return {
        "n": len(scores),
        "top1": sum(s.top1 for s in scores) / len(scores),
        "top5": sum(s.top5 for s in scores) / len(scores),
        "median_error_cm": statistics.median(s.error_cm for s in scores),
        "median_rank": statistics.median(s.rank for s in scores),
        "chance_top1": statistics.fmean(s.chance_top1 for s in scores),
    }


class LocalizationEvaluation(BaseModel):
    """The harness's numbers: pooled over every query of every scene, and per preset."""

    n: int
    top1: float
    top5: float
    median_error_cm: float
    chance_top1: float
    per_preset: dict[str, dict[str, Any]]
    results: list[TaskResult]


def evaluate_localization(
    perception: Perception,
    rig_factory: Callable[[str, int], Rig] = make_scene_rig,
    n_queries: int = 50,
    presets: Sequence[str] = LOCALIZE_PRESETS,
    seed: int = EVAL_SEED_BASE,
    out_dir: Path | None = None,
    region: Region | None = None,
    stride_m: float = 0.01,
    rotations: int = 4,
    temperature: float = 0.1,
    figures_per_scene: int = 1,
    method: PatchMethod = "dense",
) -> LocalizationEvaluation:
    """``n_queries`` (the paper-level run uses >= 50) spread evenly over one scene per preset
    (``rig_factory(preset, seed + i)``), one overview per scene."""
    if n_queries < 1 or not presets:
        raise TaskError("localisation evaluation needs at least one query and one preset")
    results: list[TaskResult] = []
    scores: list[QueryScore] = []
    per_preset: dict[str, dict[str, Any]] = {}
    shares = even_shares(n_queries, len(presets))
    for i, preset in enumerate(presets):
        k = shares[i]
        if k == 0:
            continue
        result = run_localize(
            perception,
            rig_factory(preset, seed + i),
            seed + i,
            out_dir,
            queries=k,
            region=region,
            stride_m=stride_m,
            rotations=rotations,
            temperature=temperature,
            figures=figures_per_scene,
            method=method,
        )
        results.append(result)
        these = [QueryScore.model_validate(q) for q in result.details["queries"]]
        scores += these
        per_preset[preset] = summarize(these)
    pooled = summarize(scores)
    return LocalizationEvaluation(
        n=pooled["n"],
        top1=pooled["top1"],
        top5=pooled["top5"],
        median_error_cm=pooled["median_error_cm"],
        chance_top1=pooled["chance_top1"],
        per_preset=per_preset,
        results=results,
    )
