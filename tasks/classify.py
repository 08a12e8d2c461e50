"""Feature classification on towels (paper IV-E "Feature Classifier", Table IV): is this tactile
reading a towel corner, an edge or the interior?

The classifier is built from vision only, as in the paper: 4 canonical camera images per class,
each augmented 100 times with the training augmentation (``dataset.augment.draw_params`` +
``apply_numpy``: rotation, shift, flip and colour jitter of the camera image), embedded by the
vision encoder, and a weighted k-NN (k = 50, :class:`tasks.primitives.KnnClassifier`) over them
is queried with tactile embeddings.

Canonical images are taken by the rig's camera on a ``towels`` scene whose seed differs from
the test scene's (a different layout: the same kinds of towel, never the same towel), at points
chosen from the sim's ground truth. Test queries are tactile presses on the test scene at points
labelled the same way. The labelling rule (:func:`label_at`), with the 16 mm field as footprint:

- every feature under the footprint belongs to the one towel (no other towel near, so what is
  seen and felt is that towel alone and nothing lies on top of it);
- corner: the point lies within the towel's corner feature (1 cm around the corner);
- edge: the point lies on an edge band (4 mm of the edge line) and no corner feature reaches
  into the footprint;
- interior: no edge band or corner reaches into the footprint.

Points are proposed near the intended feature (a corner moved 2-6 mm inward along the diagonal;
an edge point at least 2.5 cm from the corners, 0-3 mm inward; an interior point at least 2.5 cm
inside every edge) and kept only where :func:`label_at` gives the intended class.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
from pydantic import BaseModel

from dataset.augment import apply_numpy, draw_params, prescale
from hardware.base import GroundTruth
from hardware.errors import ContactNotFoundError
from hardware.registry import Rig
from hardware.sim.surface import Feature
from hardware.sim.world import SimWorld
from schemas.geometry import Pose
from tasks.errors import TaskError
from tasks.motion import look_at
from tasks.perception import Perception, trial_background
from tasks.primitives import KnnClassifier
from tasks.results import TaskResult
from tasks.scene import EVAL_SEED_BASE, even_shares, make_scene_rig
from tasks.touch import press
from tasks.vision_batch import embed_vision_fast

U8 = npt.NDArray[np.uint8]
F32 = npt.NDArray[np.float32]

CLASSES: tuple[str, ...] = ("corner", "edge", "interior")
CANONICAL_PER_CLASS = 4
AUGMENTATIONS = 100
K = 50
FIELD_M = 0.016  # the footprint the labelling rule looks at: the 16 mm field of both views
CORNER_INSET_M = (0.002, 0.006)
EDGE_INSET_M = (0.0, 0.003)
AWAY_FROM_CORNER_M = 0.025
INTERIOR_INSET_M = 0.025
SURFACE_MARGIN_M = 0.012
CANONICAL_SALT = 0xC1A5
QUERY_SALT = 0xC1A6
AUGMENT_SALT = 0xC1A7
CANONICAL_SEED_XOR = 0x5A5A5  # canonical scene seed = test seed ^ this: never the test scene
MAX_TRIES = 4000
# dataset.augment warps a tactile image with every pair; the classifier uses vision only, so a
# blank 16 mm square stands in for it
_NO_TACTILE = np.zeros((16, 16, 3), np.uint8)
_NO_TACTILE_MM = 1.0


@dataclass(frozen=True)
class LabelledPoint:
    x: float
    y: float
    label: str
    towel_id: int


# --- ground-truth labels ----------------------------------------------------------------------


def label_at(truth: GroundTruth, x: float, y: float) -> tuple[str, int] | None:
    """The class of (x, y) by the rule in the module doc, and its towel's id; None: ambiguous
    (another object near, not on a towel, or an edge that also reaches a corner)."""
    field = truth.features_under(Pose(x=x, y=y, z=0.0), FIELD_M, FIELD_M)
    owners = {h.object_id for h in field}
    towels = {h.object_id for h in field if h.kind == "towel"}
    if len(owners) != 1 or len(towels) != 1:
        return None
    towel = next(iter(towels))
    at = {h.kind for h in truth.features_under(Pose(x=x, y=y, z=0.0), 0.0005, 0.0005)}
    if "towel" not in at:
        return None
    near = {h.kind for h in field}
    if "towel_corner" in at:
        return "corner", towel
    if "towel_edge" in at and "towel_corner" not in near:
        return "edge", towel
    if "towel_edge" not in near and "towel_corner" not in near:
        return "interior", towel
    return None


def _sim_world(rig: Rig) -> SimWorld:
    world = rig.capabilities.extras.get("sim_world")
    if not isinstance(world, SimWorld) or rig.capabilities.ground_truth is None:
        raise TaskError(
            "feature classification picks its canonical and query points from the sim's ground "
            "truth; this rig has none"
        )
    return world


def _towel_frame(feature: Feature) -> tuple[float, float, float, float, float]:
    """(x0, y0, yaw, half_u, half_v) of a towel's rectangle."""
    assert feature.half_size is not None
    return feature.x, feature.y, feature.yaw, feature.half_size[0], feature.half_size[1]


def _propose(label: str, towel: Feature, rng: np.random.Generator) -> tuple[float, float]:
    """A point near the intended class on ``towel`` (checked afterwards by :func:`label_at`)."""
    x0, y0, yaw, hu, hv = _towel_frame(towel)
    if label == "corner":
        su, sv = rng.choice([-1.0, 1.0]), rng.choice([-1.0, 1.0])
        d = float(rng.uniform(*CORNER_INSET_M)) / math.sqrt(2.0)
        u, v = su * (hu - d), sv * (hv - d)
    elif label == "edge":
        inset = float(rng.uniform(*EDGE_INSET_M))
        if rng.random() < 0.5:  # an edge along u (v = +-hv) or along v
            span = hu - AWAY_FROM_CORNER_M
            u, v = float(rng.uniform(-span, span)), float(rng.choice([-1.0, 1.0])) * (hv - inset)
        else:
            span = hv - AWAY_FROM_CORNER_M
            u, v = float(rng.choice([-1.0, 1.0])) * (hu - inset), float(rng.uniform(-span, span))
    else:
        su, sv = max(0.0, hu - INTERIOR_INSET_M), max(0.0, hv - INTERIOR_INSET_M)
        u, v = float(rng.uniform(-su, su)), float(rng.uniform(-sv, sv))
    c, s = math.cos(yaw), math.sin(yaw)
    return x0 + c * u - s * v, y0 + s * u + c * v


def labelled_points(rig: Rig, counts: dict[str, int], seed: int, salt: int) -> list[LabelledPoint]:
    """``counts[label]`` points per class on the rig's towels, deterministic from ``seed``."""
    world = _sim_world(rig)
    truth = rig.capabilities.ground_truth
    assert truth is not None
    towels = [f for f in world.surface.features if f.kind == "towel"]
    if not towels:
        raise TaskError(f"scene {world.scene.preset} seed {world.scene.seed} has no towel")
    size = world.surface.size_m
    rng = np.random.default_rng([salt, seed])
    out: list[LabelledPoint] = []
    for label in CLASSES:
        found = 0
        for _ in range(MAX_TRIES):
            if found >= counts.get(label, 0):
                break
            towel = towels[int(rng.integers(len(towels)))]
            x, y = _propose(label, towel, rng)
            m = SURFACE_MARGIN_M
            if not (m <= x <= size - m and m <= y <= size - m):
                continue
            got = label_at(truth, x, y)
            if got is not None and got[0] == label:
                out.append(LabelledPoint(x, y, label, got[1]))
                found += 1
        if found < counts.get(label, 0):
            raise TaskError(
                f"found only {found} of {counts[label]} unambiguous {label} points on "
                f"{world.scene.preset} seed {world.scene.seed}"
            )
    return out


# --- the classifier ---------------------------------------------------------------------------


@dataclass(frozen=True)
class CanonicalSet:
    """The fitted classifier and where its canonical images came from."""

    classifier: KnnClassifier
    points: list[LabelledPoint]
    seed: int
    n_embeddings: int


def augmented_views(
    perception: Perception, image: U8, mm_per_px: float, n: int, seed: Sequence[int]
) -> U8:
    """(n, S, S) training-augmented vision views of one camera image (rotation, shift, flip and
    colour jitter drawn as during training, from ``default_rng([*seed, j])``)."""
    config = replace(perception.config, geometry=True, color=True, vision_channels=1)
    scaled, mm = prescale(image, mm_per_px, config)
    size = config.size
    out = np.empty((n, size, size), np.uint8)
    for j in range(n):
        params = draw_params(np.random.default_rng([*seed, j]), config, mm, _NO_TACTILE_MM)
        vision, _ = apply_numpy(scaled, _NO_TACTILE, params, config)
        out[j] = np.clip(np.rint(vision[0].numpy() * 255.0), 0, 255).astype(np.uint8)
    return out


def build_classifier(
    perception: Perception,
    canonical_rig: Rig,
    seed: int,
    per_class: int = CANONICAL_PER_CLASS,
    augmentations: int = AUGMENTATIONS,
    k: int = K,
) -> CanonicalSet:
    """Canonical camera images on ``canonical_rig`` at ground-truth points, augmented, embedded
    and fitted into a k-NN."""
    points = labelled_points(canonical_rig, dict.fromkeys(CLASSES, per_class), seed, CANONICAL_SALT)
    connected_here = not canonical_rig.arm.is_connected
    if connected_here:
        canonical_rig.connect()
    try:
        frames = [look_at(canonical_rig, p.x, p.y) for p in points]
    finally:
        if connected_here:
            canonical_rig.disconnect()
    views = np.concatenate(
        [
            augmented_views(
                perception, f.image, f.mm_per_px, augmentations, [AUGMENT_SALT, seed, i]
            )
            for i, f in enumerate(frames)
        ]
    )
    labels = [p.label for p in points for _ in range(augmentations)]
    embeddings = embed_vision_fast(perception, views)
    return CanonicalSet(KnnClassifier(k).fit(embeddings, labels), points, seed, len(labels))


# --- scoring ----------------------------------------------------------------------------------


def confusion_summary(pairs: Sequence[tuple[str, str]]) -> dict[str, Any]:
    """Per-class accuracy, N and primary confusor (the mode of the misclassifications; ties go
    to the class listed first), overall accuracy and the confusion matrix, from (true, pred)."""
    confusion = {t: dict.fromkeys(CLASSES, 0) for t in CLASSES}
    for true, pred in pairs:
        confusion[true][pred] += 1
    per_class: dict[str, dict[str, Any]] = {}
    for c in CLASSES:
        n = sum(confusion[c].values())
        wrong = Counter({p: m for p, m in confusion[c].items() if p != c and m > 0})
        confusor = max(wrong, key=lambda p: (wrong[p], -CLASSES.index(p))) if wrong else None
        per_class[c] = {
            "accuracy": confusion[c][c] / n if n else None,
            "n": n,
            "primary_confusor": confusor,
        }
    n = len(pairs)
    correct = sum(1 for t, p in pairs if t == p)
    return {
        "accuracy": correct / n if n else None,
        "n": n,
        "per_class": per_class,
        "confusion": confusion,
    }


def confusion_figure(confusion: dict[str, dict[str, int]], title: str = "") -> U8:
    """A confusion-matrix image (BGR): rows true class, columns predicted, shaded by row share."""
    cell, left, top = 110, 120, 70
    img = np.full(
        (top + cell * len(CLASSES) + 20, left + cell * len(CLASSES) + 20, 3), 255, np.uint8
    )
    font = cv2.FONT_HERSHEY_SIMPLEX
    cv2.putText(img, title or "true \\ predicted", (10, 25), font, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
    for j, c in enumerate(CLASSES):
        cv2.putText(img, c, (left + j * cell + 10, top - 12), font, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(img, c, (10, top + j * cell + cell // 2), font, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
    for i, t in enumerate(CLASSES):
        n = max(1, sum(confusion[t].values()))
        for j, p in enumerate(CLASSES):
            share = confusion[t][p] / n
            shade = round(255 * (1 - share))
            colour = (255, shade, shade) if t == p else (shade, shade, 255)
            x0, y0 = left + j * cell, top + i * cell
            cv2.rectangle(img, (x0, y0), (x0 + cell - 2, y0 + cell - 2), colour, -1)
            text = f"{confusion[t][p]} ({share:.0%})"
            ink = (255, 255, 255) if share > 0.6 else (0, 0, 0)
            cv2.putText(img, text, (x0 + 8, y0 + cell // 2), font, 0.5, ink, 1, cv2.LINE_AA)
    return img


# --- the task on a rig ------------------------------------------------------------------------


def canonical_seed_for(seed: int) -> int:
    return seed ^ CANONICAL_SEED_XOR


def _query_counts(n: int) -> dict[str, int]:
    return dict(zip(CLASSES, even_shares(n, len(CLASSES)), strict=True))


def run_classify(
    perception: Perception,
    rig: Rig,
    seed: int,
    out_dir: Path | None = None,
    n_queries: int = 54,
    canonical: CanonicalSet | None = None,
) -> TaskResult:
    """Classify ``n_queries`` tactile presses (balanced over the classes) on the rig's towels.

    ``canonical``: a classifier built beforehand (the evaluation shares one over its scenes);
    by default one is built on a ``towels`` scene at :func:`canonical_seed_for` ``(seed)``.
    """
    if n_queries < 1:
        raise TaskError(f"n_queries must be >= 1, got {n_queries}")
    if canonical is None:
        c_seed = canonical_seed_for(seed)
        canonical = build_classifier(
            perception, make_scene_rig("towels", c_seed, base=rig.config), c_seed
        )
    points = labelled_points(rig, _query_counts(n_queries), seed, QUERY_SALT)
    rng = np.random.default_rng([QUERY_SALT, seed, 1])
    connected_here = not rig.arm.is_connected
    if connected_here:
        rig.connect()
    queries: list[dict[str, Any]] = []
    pairs: list[tuple[str, str]] = []
    try:
        started_ns = rig.arm.now_ns()
        first = points[0] if points else None
        background = trial_background(perception, rig, (first.x, first.y), 0.0) if first else None
        for p in points:
            yaw = float(rng.uniform(0.0, math.pi / 4))  # the collector's yaw range
            try:
                touch = press(rig, p.x, p.y, yaw)
            except ContactNotFoundError:
                continue
            emb = perception.embed_tactile(touch.tactile.image, touch.tactile.mm_per_px, background)
            pred, shares = canonical.classifier.predict(emb)
            pairs.append((p.label, pred))
            queries.append(
                {"x": touch.pose.x, "y": touch.pose.y, "yaw": yaw, "true": p.label,
                 "predicted": pred, "shares": shares}
            )  # fmt: skip
        duration_s = (rig.arm.now_ns() - started_ns) / 1e9
    finally:
        if connected_here:
            rig.disconnect()
    summary = confusion_summary(pairs)
    figure: str | None = None
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        path = out_dir / f"classify_{seed}.png"
        title = f"towels seed {seed}: {summary['accuracy'] or 0:.0%} of {summary['n']}"
        cv2.imwrite(str(path), confusion_figure(summary["confusion"], title))
        figure = str(path)
    return TaskResult(
        task="classify",
        method="ssvtp",
        preset=rig.config.sim.scene.preset,
        seed=seed,
        score=summary["accuracy"],
        trajectory=[(q["x"], q["y"]) for q in queries],
        readings=len(queries),
        duration_s=duration_s,
        thresholds={"k": float(canonical.classifier.k), "augmentations": float(AUGMENTATIONS)},
        details={
            **summary,
            "canonical_seed": canonical.seed,
            "canonical_points": [
                {"x": p.x, "y": p.y, "label": p.label, "towel": p.towel_id}
                for p in canonical.points
            ],
            "canonical_embeddings": canonical.n_embeddings,
            "queries": queries,
        },
        figure=figure,
    )


class ClassificationEvaluation(BaseModel):
    """Table IV's numbers pooled over the test scenes, and each scene's run."""

    n: int
    accuracy: float | None
    per_class: dict[str, dict[str, Any]]
    confusion: dict[str, dict[str, int]]
    canonical_seed: int
    results: list[TaskResult]


def evaluate_classification(
    perception: Perception,
    rig_factory: Callable[[str, int], Rig] = make_scene_rig,
    n_queries: int = 108,
    scenes: int = 2,
    seed: int = EVAL_SEED_BASE,
    out_dir: Path | None = None,
) -> ClassificationEvaluation:
    """``n_queries`` (the paper: 109 on 2 towels; use >= 100) over ``scenes`` towels scenes at
    ``seed``, ``seed + 1``...; one classifier, from a towels scene at ``seed + scenes`` (a layout
    none of the test scenes has), serves them all."""
    if scenes < 1 or n_queries < scenes:
        raise TaskError("classification evaluation needs at least one query per scene")
    c_seed = seed + scenes
    canonical = build_classifier(perception, rig_factory("towels", c_seed), c_seed)
    results = []
    pairs: list[tuple[str, str]] = []
    for i, k in enumerate(even_shares(n_queries, scenes)):
        result = run_classify(
            perception, rig_factory("towels", seed + i), seed + i, out_dir, k, canonical
        )
        results.append(result)
        pairs += [(q["true"], q["predicted"]) for q in result.details["queries"]]
    pooled = confusion_summary(pairs)
    return ClassificationEvaluation(
        n=pooled["n"],
        accuracy=pooled["accuracy"],
        per_class=pooled["per_class"],
        confusion=pooled["confusion"],
        canonical_seed=c_seed,
        results=results,
    )
