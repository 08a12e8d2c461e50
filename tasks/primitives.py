"""The paper's perception primitives over embeddings (Sections IV-D, IV-E): pure numpy, no torch.

Everything here takes embeddings (or rotation distributions) that a runner computed with
:class:`tasks.perception.Perception` and returns a decision, so the rules are unit-tested on
constructed streams and the same code drives the sim and a real rig.

- :class:`AnomalyDetector` (|B_h| = 40, m1 = 0.3, n1 = 20) and :class:`FeatureSearch`
  (m2 = 0.6, n2 = 60) share one active-confirmation rule, :class:`ConfirmingTrigger`: a reading
  that crosses the threshold makes a *candidate* (the runner slows to 20 %), the next ``confirm``
  readings are scored, and the median of those scores decides *confirmed* (stop) or *rejected*
  (resume at full speed).
- :class:`EdgeFollower`: heading from the rotation network's distribution, smoothed, and a
  centering offset from the confidence of two laterally shifted reference views.
- :func:`localization_heatmap` and :class:`KnnClassifier`: the passive modules.
- :func:`adaptive_search_threshold` (the original code's rule) and
  :func:`calibrate_similarity_threshold` (a threshold fitted to labelled scores: the paper names
  threshold sensitivity as its main limitation).

Conventions. Embeddings are rows of float32; cosine similarities are computed after normalising,
so a slightly off-unit embedding does not bias a threshold. Angles are radians, counter-clockwise.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

F32 = npt.NDArray[np.float32]
State = Literal["warmup", "normal", "candidate", "confirmed", "rejected"]
HalfTurn = Literal["fold", "twin"]
HALF_TURN_RULES: tuple[str, ...] = ("fold", "twin")

SLOW_SPEED = 0.2  # the paper: "slowed to 20 % speed when a candidate is detected"


# --- input checks -----------------------------------------------------------------------------


def _vector(x: npt.ArrayLike, name: str, dim: int | None = None) -> npt.NDArray[np.float64]:
    """A finite 1-D float64 vector (of length ``dim`` when given), or a ValueError."""
    v = np.asarray(x, dtype=np.float64)
    if v.ndim != 1 or v.size == 0:
        raise ValueError(f"{name} must be a non-empty 1-D vector, got shape {v.shape}")
    if dim is not None and v.shape[0] != dim:
        raise ValueError(f"{name} has dimension {v.shape[0]}, expected {dim}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name} contains NaN or infinity")
    return v


def _unit(v: npt.NDArray[np.float64], name: str) -> npt.NDArray[np.float64]:
    norm = float(np.linalg.norm(v))
    if norm < 1e-12:
        raise ValueError(f"{name} is a zero vector; an embedding must have a direction")
    return v / norm


def _unit_rows(x: npt.ArrayLike, name: str, dim: int | None = None) -> npt.NDArray[np.float64]:
    """(N, d) rows normalised to unit length; N >= 1, finite, no zero rows."""
    m = np.asarray(x, dtype=np.float64)
    if m.ndim != 2 or m.shape[0] == 0 or m.shape[1] == 0:
        raise ValueError(f"{name} must be a non-empty (N, d) array, got shape {m.shape}")
    if dim is not None and m.shape[1] != dim:
        raise ValueError(f"{name} has dimension {m.shape[1]}, expected {dim}")
    if not np.all(np.isfinite(m)):
        raise ValueError(f"{name} contains NaN or infinity")
    norms = np.linalg.norm(m, axis=1, keepdims=True)
    if np.any(norms < 1e-12):
        raise ValueError(f"{name} has a zero row; every embedding must have a direction")
    out: npt.NDArray[np.float64] = m / norms
    return out


# --- active confirmation (anomaly detection and feature search) -------------------------------


@dataclass(frozen=True)
class Decision:
    """What a sliding primitive says about one reading, and what the runner should do."""

    state: State
    score: float  # the statistic compared with the threshold (median cosine similarity etc.)
    speed_factor: float  # 1.0 normally, 0.2 while confirming a candidate
    stop: bool  # True once confirmed: the runner stops the robot here


class ConfirmingTrigger:
    """The paper's active confirmation on a stream of scores, shared by every sliding detector.

    A score that crosses ``threshold`` (strictly below it with ``fire_below``, strictly above it
    otherwise) makes that reading a *candidate*: speed drops to 20 % and the next ``confirm``
    readings are the confirmation readings. At the last of them the median of their ``confirm``
    scores (the trigger reading itself not counted: it crossed by definition) decides: still
    across the threshold -> *confirmed* (stop), else *rejected* (full speed again). A confirmed
    trigger is latched: further scores return the same stop decision until :meth:`reset`.

    The median makes a blip of fewer than ``confirm / 2`` crossing readings inside the
    confirmation readings a rejection, and a lasting change a confirmation ``confirm`` readings
    after it began.
    """

    def __init__(self, threshold: float, confirm: int, fire_below: bool) -> None:
        if confirm < 1:
            raise ValueError(f"confirm must be >= 1 reading, got {confirm}")
        if not math.isfinite(threshold):
            raise ValueError(f"threshold must be finite, got {threshold}")
        self.threshold = float(threshold)
        self.confirm = int(confirm)
        self.fire_below = fire_below
        self._pending: list[float] | None = None  # confirmation scores while confirming
        self._confirmed: Decision | None = None

    @property
    def confirming(self) -> bool:
        """True between a candidate and its verdict (readings then must not enter a window)."""
        return self._pending is not None

    @property
    def confirmed(self) -> bool:
        return self._confirmed is not None

    def crosses(self, score: float) -> bool:
        return score < self.threshold if self.fire_below else score > self.threshold

    def reset(self) -> None:
        self._pending = None
        self._confirmed = None

    def update(self, score: float) -> Decision:
        if self._confirmed is not None:
            return self._confirmed
        if self._pending is None:
            if self.crosses(score):
                self._pending = []
                return Decision("candidate", score, SLOW_SPEED, False)
            return Decision("normal", score, 1.0, False)
        self._pending.append(score)
        if len(self._pending) < self.confirm:
            return Decision("candidate", score, SLOW_SPEED, False)
        median = float(np.median(self._pending))
        self._pending = None
        if self.crosses(median):
            self._confirmed = Decision("confirmed", median, 0.0, True)
            return self._confirmed
        return Decision("rejected", median, 1.0, False)


class NormalWindow:
    """The last ``history`` normal readings of a sliding detector and the trigger that judges each
    new one: the window rules every anomaly detector shares, whatever its score.

    - Warm-up: the first ``history`` readings only fill the window (state "warmup", never fires).
    - Afterwards a reading enters the window only when the trigger calls it normal, so readings
      from a candidate to its verdict never do: an anomaly being confirmed cannot become the
      normal it is compared with, and after a rejection the window is the one from before.
    """

    def __init__(self, history: int, trigger: ConfirmingTrigger) -> None:
        if history < 1:
            raise ValueError(f"history must be >= 1 reading, got {history}")
        self.history = int(history)
        self.trigger = trigger
        self._items: deque[npt.NDArray[np.floating]] = deque(maxlen=self.history)

    def __len__(self) -> int:
        return len(self._items)

    def stack(self) -> npt.NDArray[np.floating]:
        """The window's readings stacked along a new first axis (call only when non-empty)."""
        return np.stack(self._items)

    def reset(self) -> None:
        self._items.clear()
        self.trigger.reset()

    def step(self, item: npt.NDArray[np.floating], score: float) -> Decision:
        """Judge ``score`` (the reading ``item`` scored against the window as it was)."""
        if len(self._items) < self.history:
            self._items.append(item)
            return Decision("warmup", score, 1.0, False)
        decision = self.trigger.update(score)
        if decision.state == "normal":
            self._items.append(item)
        return decision


class AnomalyDetector:
    """Paper IV-D: the median cosine similarity of the current tactile embedding to a window of
    earlier ones falls below m1 and stays there over n1 confirmation readings.

    The window of :class:`NormalWindow` (warm-up, then normal readings only; during warm-up the
    score is the median against the readings so far, 1.0 for the very first). Confirmed: the
    detector latches (stop) until :meth:`reset`.
    """

    def __init__(self, history: int = 40, threshold: float = 0.3, confirm: int = 20) -> None:
        self._window = NormalWindow(history, ConfirmingTrigger(threshold, confirm, fire_below=True))
        self._dim: int | None = None

    @property
    def history(self) -> int:
        return self._window.history

    @property
    def threshold(self) -> float:
        return self._window.trigger.threshold

    @property
    def window_size(self) -> int:
        return len(self._window)

    def reset(self) -> None:
        """Forget the window and any candidate (a new slide)."""
        self._window.reset()

    def score(self, embedding: F32) -> float:
        """Median cosine similarity of ``embedding`` to the window (no state change)."""
        e = _unit(_vector(embedding, "embedding", self._dim), "embedding")
        return self._score(e)

    def _score(self, e: npt.NDArray[np.float64]) -> float:
        if not self._window:
            return 1.0
        return float(np.median(self._window.stack() @ e))

    def update(self, embedding: F32) -> Decision:
        e = _unit(_vector(embedding, "embedding", self._dim), "embedding")
        self._dim = e.shape[0]
        return self._window.step(e, self._score(e))


class FeatureSearch:
    """Paper IV-D: the cosine similarity of the current tactile embedding to a visual query
    rises above m2, and the median over n2 confirmation readings stays above it.

    No window and no warm-up: the reference is the query. Distractors (different from both the
    background and the query) never rise above the threshold, which is what anomaly detection,
    the paper's baseline for this task, cannot tell apart.
    """

    def __init__(self, query: F32, threshold: float = 0.6, confirm: int = 60) -> None:
        self.query = _unit(_vector(query, "query"), "query")
        self.trigger = ConfirmingTrigger(threshold, confirm, fire_below=False)

    @property
    def threshold(self) -> float:
        return self.trigger.threshold

    def reset(self) -> None:
        self.trigger.reset()

    def score(self, embedding: F32) -> float:
        e = _unit(_vector(embedding, "embedding", self.query.shape[0]), "embedding")
        return float(e @ self.query)

    def update(self, embedding: F32) -> Decision:
        return self.trigger.update(self.score(embedding))


def adaptive_search_threshold(
    query: F32,
    reference_tactile: F32,
    top: int = 400,
    margin: float = 0.2,
    reduce: Literal["max", "mean"] = "max",
) -> float:
    """The original code's search threshold: the largest of the ``top`` highest similarities of
    reference tactile embeddings (N, d) (the training set's) to the query, minus ``margin``.

    Taken literally ("max of the top-400") the top-``top`` selection does not change the result:
    it is the best-matching reference reading's similarity minus the margin, i.e. "fire when a
    reading is within ``margin`` of the best match the data holds". ``reduce="mean"`` uses the
    mean of the top ``top`` instead, which one outlier cannot raise (not the original rule).
    With fewer than ``top`` references all of them are used.
    """
    if top < 1:
        raise ValueError(f"top must be >= 1, got {top}")
    if not math.isfinite(margin):
        raise ValueError(f"margin must be finite, got {margin}")
    q = _unit(_vector(query, "query"), "query")
    refs = _unit_rows(reference_tactile, "reference_tactile", q.shape[0])
    sims = refs @ q
    k = min(top, sims.shape[0])
    best = np.partition(sims, sims.shape[0] - k)[sims.shape[0] - k :]
    value = float(best.max()) if reduce == "max" else float(best.mean())
    return value - float(margin)


def calibrate_similarity_threshold(
    positive: F32 | npt.ArrayLike, negative: F32 | npt.ArrayLike, fire_above: bool | None = None
) -> float:
    """The threshold that best separates scores of "should fire" (positive) from "should not
    fire" (negative) cases: maximal balanced accuracy (mean of the two hit rates, so unequal
    counts do not pull it), and among equally good cuts the midpoint of the widest gap between
    neighbouring scores (the most margin on both sides).

    ``fire_above``: True for similarity to a query (search: fire when score > threshold),
    False for anomaly scores (fire when below); None infers it from which side the positives'
    median lies. Candidate cuts lie strictly between distinct observed scores (and just outside
    their range), so ``>`` and ``>=`` give the same result on the calibration scores.
    """
    pos = np.asarray(positive, dtype=np.float64).ravel()
    neg = np.asarray(negative, dtype=np.float64).ravel()
    if pos.size == 0 or neg.size == 0:
        raise ValueError("need at least one positive and one negative score")
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(neg))):
        raise ValueError("scores contain NaN or infinity")
    if fire_above is None:
        fire_above = bool(np.median(pos) >= np.median(neg))
    values = np.unique(np.concatenate([pos, neg]))
    spread = float(values[-1] - values[0]) or 1.0
    edge = 0.05 * spread
    # cut i lies between bounds[i] and bounds[i + 1]
    bounds = np.concatenate([[values[0] - 2 * edge], values, [values[-1] + 2 * edge]])
    cuts = (bounds[:-1] + bounds[1:]) / 2
    gaps = bounds[1:] - bounds[:-1]
    if fire_above:
        tpr = (pos[None, :] > cuts[:, None]).mean(axis=1)
        tnr = (neg[None, :] <= cuts[:, None]).mean(axis=1)
    else:
        tpr = (pos[None, :] < cuts[:, None]).mean(axis=1)
        tnr = (neg[None, :] >= cuts[:, None]).mean(axis=1)
    balanced = (tpr + tnr) / 2
    best = np.flatnonzero(balanced >= balanced.max() - 1e-12)
    return float(cuts[best[np.argmax(gaps[best])]])


# --- edge following ---------------------------------------------------------------------------


@dataclass(frozen=True)
class FollowCommand:
    """One step of edge following, in the tool frame (x along tool +x, counter-clockwise)."""

    heading: float  # radians, the smoothed direction R^_t
    lateral: float  # centering offset T_t in half view widths, + = left of the heading
    confidence: float  # variance-confidence of the centre prediction
    raw_heading: float = math.nan  # this reading's R_t before smoothing

    def direction(self, lateral_gain: float = 1.0) -> tuple[float, float]:
        """The paper's sliding direction R^_t + T_t as a tool-frame (x, y) vector: the unit
        heading plus ``lateral_gain * lateral`` times its left normal (not normalised)."""
        c, s = math.cos(self.heading), math.sin(self.heading)
        t = lateral_gain * self.lateral
        return (c - t * s, s + t * c)


def wrap_angle(a: float) -> float:
    """``a`` in (-pi, pi]."""
    w = math.remainder(a, 2 * math.pi)
    return math.pi if w == -math.pi else w


def rotation_confidence(probs: F32) -> float:
    """Population variance of a distribution over bins (training.rotation.confidence)."""
    return float(np.var(np.asarray(probs, dtype=np.float64)))


def _refined_angle(p: npt.NDArray[np.float64], best: int, width: float | None = None) -> float:
    """Bin ``best``'s centre moved towards its heavier neighbour (training.rotation.direction),
    on the circle of ``p``'s bins, each ``width`` wide (default: the full turn)."""
    n = p.shape[0]
    width = 2 * math.pi / n if width is None else width
    prev, nxt = p[(best - 1) % n], p[(best + 1) % n]
    total = max(float(prev + p[best] + nxt), 1e-12)
    return float(best * width + width * float(nxt - prev) / total) % float(n * width)


def fold_half_turn(probs: F32) -> tuple[npt.NDArray[np.float64], float]:
    """A distribution over N_b turns folded onto the half circle, and the folded bins' width.

    Bin k's centre is k * 360 / N_b degrees; modulo 180 degrees it lands on (2k mod N_b) * 180 /
    N_b. For even N_b bin k and its opposite k + N_b / 2 share a folded bin (N_b / 2 of them,
    as wide as before); for odd N_b the opposite of a centre falls between two centres, so the
    N_b folded centres interleave at half the width.
    """
    p = np.asarray(probs, dtype=np.float64)
    n = p.shape[0]
    if n % 2 == 0:
        return p[: n // 2] + p[n // 2 :], 2 * math.pi / n
    folded = np.zeros(n)
    folded[(2 * np.arange(n)) % n] = p
    return folded, math.pi / n


def rotation_axis(probs: F32) -> float:
    """The line a distribution over turns supports, whichever its sense: the heaviest bin of
    :func:`fold_half_turn` moved towards its heavier neighbour; radians in [0, pi)."""
    q, width = fold_half_turn(probs)
    return _refined_angle(q, int(np.argmax(q)), width)


def rotation_modes(probs: F32, mode_ratio: float = 0.5) -> list[float]:
    """Relative rotations (radians in [0, 2pi)) the distribution supports: the refined best bin,
    and the refined best bin of the opposite half circle (centres more than 90 degrees away)
    when its probability is at least ``mode_ratio`` times the best's: the +-180 degree twin a
    symmetric feature (a cable, a seam) produces."""
    p = np.asarray(probs, dtype=np.float64)
    n = p.shape[0]
    best = int(np.argmax(p))
    modes = [_refined_angle(p, best)]
    offsets = (np.arange(n) - best) % n
    far = np.minimum(offsets, n - offsets) * (360.0 / n) > 90.0 + 1e-9
    if np.any(far):
        idx = np.flatnonzero(far)
        second = int(idx[np.argmax(p[idx])])
        if p[second] >= mode_ratio * p[best] and p[second] > 0:
            modes.append(_refined_angle(p, second))
    return modes


def reference_shifts_mm(field_mm: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """The ``shift_mm`` (``dataset.augment.view``'s convention: x right, y down on screen) that
    moves a reference view's content half its width to the left and to the right of its
    direction to follow (its +x axis, after any ``angle_deg`` that made it so).

    Left of +x, counter-clockwise as seen on screen, is up, i.e. -y on screen. The left view
    matches a tactile image whose feature lies left of its centre: if it is the most confident,
    the sensor should move left (``lateral = +1``).
    """
    half = field_mm / 2.0
    return (0.0, -half), (0.0, half)


class EdgeFollower:
    """Paper IV-D "Edge Following" with the smoothing of Section V.

    Heading. The rotation network says by how much the current tactile image is turned
    (counter-clockwise) relative to the reference visual image: bin k is centred on
    k * 360 / N_b degrees, the same label the training augmentation writes for a tactile image
    rotated by that angle (``dataset.augment.rotation_label``). The reference's direction to
    follow is its +x axis (image columns; a runner turns the reference view so that it is), so
    in the tactile image the direction to follow is +x turned by the relative rotation. Image
    columns run along tool +x and rows along tool -y, so counter-clockwise on screen is
    counter-clockwise in the tool frame: **raw heading R_t = the relative rotation**. Of the
    distribution's two senses the one nearest the previous smoothed heading wins: with
    ``half_turn = "fold"`` (the default) the line is the distribution's heaviest axis
    (:func:`rotation_axis`, bins opposite each other counted together) and the previous heading
    alone gives its sense; with ``"twin"`` the best bin wins unless its +-180 degree twin holds at
    least ``mode_ratio`` of it (:func:`rotation_modes`). A cable or a seam looks the same either
    way round, so a network trained over the full turn splits, or arbitrarily breaks, the tie
    between the senses; the sense the slide goes in is the one continuity says (BENCHMARKS.md
    "Edge following: a line's sense from the previous heading": under "twin" 18 of Table III's
    30 trials turned back at the first readings).

    Smoothing: R^_t = lambda R_t + (1 - lambda) R^_{t-1} on unit vectors, renormalised each
    step (R^ is a direction; left unnormalised its length would shrink at every turn and give
    later readings more weight). R^_0 is ``initial_heading``, the direction the runner was told
    to start in; a sum of exactly opposite vectors keeps R_t.

    Centering: the confidence (variance of the distribution) of the centre view and of the
    reference shifted half its width left and right of the direction to follow
    (:func:`reference_shifts_mm`); T_t is +1 (left), -1 (right) or 0 (centre), whichever is the
    most confident, the paper's "offset as the translation which maximizes confidence". Ties
    go to the centre.
    """

    def __init__(
        self,
        smoothing: float = 0.8,
        bins: int = 18,
        initial_heading: float = 0.0,
        half_turn: HalfTurn = "fold",
        mode_ratio: float = 0.5,
    ) -> None:
        if not 0.0 < smoothing <= 1.0:
            raise ValueError(f"smoothing lambda must be in (0, 1], got {smoothing}")
        if bins < 2:
            raise ValueError(f"bins must be >= 2, got {bins}")
        if half_turn not in HALF_TURN_RULES:
            raise ValueError(
                f"half_turn must be one of {', '.join(HALF_TURN_RULES)}, got {half_turn!r}"
            )
        self.smoothing = float(smoothing)
        self.bins = int(bins)
        self.half_turn = half_turn
        self.mode_ratio = float(mode_ratio)
        self._vec = np.array([math.cos(initial_heading), math.sin(initial_heading)])

    @property
    def heading(self) -> float:
        """The current smoothed heading R^_t (radians, tool frame)."""
        return math.atan2(float(self._vec[1]), float(self._vec[0]))

    def update(
        self, centre_probs: F32, left_confidence: float, right_confidence: float
    ) -> FollowCommand:
        p = _vector(centre_probs, "centre_probs", self.bins)
        if np.any(p < 0) or abs(float(p.sum()) - 1.0) > 1e-3:
            raise ValueError("centre_probs must be a probability distribution (>= 0, sum 1)")
        for name, value in (("left", left_confidence), ("right", right_confidence)):
            if not math.isfinite(value):
                raise ValueError(f"{name}_confidence must be finite, got {value}")
        previous = self.heading
        if self.half_turn == "fold":
            axis = rotation_axis(p.astype(np.float32))
            modes = [axis, axis + math.pi]
        else:
            modes = rotation_modes(p.astype(np.float32), self.mode_ratio)
        raw = min(modes, key=lambda a: abs(wrap_angle(a - previous)))
        r = np.array([math.cos(raw), math.sin(raw)])
        blended = self.smoothing * r + (1.0 - self.smoothing) * self._vec
        norm = float(np.linalg.norm(blended))
        self._vec = blended / norm if norm > 1e-9 else r
        centre = rotation_confidence(p.astype(np.float32))
        lateral = 0.0
        if max(left_confidence, right_confidence) > centre:
            lateral = 1.0 if left_confidence > right_confidence else -1.0
        return FollowCommand(self.heading, lateral, centre, wrap_angle(raw))


# --- passive modules --------------------------------------------------------------------------


def localization_heatmap(
    tactile_embedding: F32, patch_embeddings: F32, temperature: float = 0.1
) -> F32:
    """Paper IV-E "Contact Localizer": a distribution over the H x W patches of a top-down image.

    ``patch_embeddings`` (H, W, R, d): each patch embedded at R rotations (the tactile reading's
    yaw relative to the image is unknown), so a patch scores its best rotation's cosine
    similarity; a softmax of score / ``temperature`` over all patches gives (H, W) float32
    probabilities summing to 1. Cosines lie in [-1, 1]: 0.1 turns a 0.1 lead into a factor e.
    """
    if not temperature > 0:
        raise ValueError(f"temperature must be > 0, got {temperature}")
    t = _unit(_vector(tactile_embedding, "tactile_embedding"), "tactile_embedding")
    patches = np.asarray(patch_embeddings, dtype=np.float64)
    if patches.ndim != 4 or 0 in patches.shape:
        raise ValueError(f"patch_embeddings must be (H, W, R, d), got shape {patches.shape}")
    h, w, r, d = patches.shape
    if d != t.shape[0]:
        raise ValueError(f"patch embeddings have dimension {d}, the tactile embedding {t.shape[0]}")
    rows = _unit_rows(patches.reshape(-1, d), "patch_embeddings")
    scores = (rows @ t).reshape(h, w, r).max(axis=2) / temperature
    scores -= scores.max()
    probs = np.exp(scores)
    probs /= probs.sum()
    out: F32 = probs.astype(np.float32)
    return out


class KnnClassifier:
    """Paper IV-E "Feature Classifier": weighted k-NN over embeddings of augmented canonical
    visual images (k = 50), queried with a tactile embedding.

    Weights: each of the k nearest (by cosine similarity) votes with (1 + cos) / 2, the cosine
    shifted and scaled into [0, 1], so every neighbour's vote is non-negative and a closer one
    counts more; a neighbour pointing the opposite way counts nothing. k larger than the
    number of stored embeddings uses them all.
    """

    def __init__(self, k: int = 50) -> None:
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        self.k = int(k)
        self._emb: npt.NDArray[np.float64] | None = None
        self._labels: npt.NDArray[np.int64] = np.zeros(0, np.int64)
        self.classes: list[str] = []

    def fit(self, embeddings: F32, labels: Sequence[str]) -> KnnClassifier:
        emb = _unit_rows(embeddings, "embeddings")
        if len(labels) != emb.shape[0]:
            raise ValueError(f"{emb.shape[0]} embeddings but {len(labels)} labels")
        self.classes = sorted(set(labels))
        index = {c: i for i, c in enumerate(self.classes)}
        self._labels = np.array([index[c] for c in labels], dtype=np.int64)
        self._emb = emb
        return self

    def predict(self, query: F32) -> tuple[str, dict[str, float]]:
        """The label with the largest weight share, and every class's share (summing to 1).
        Ties go to the first class in sorted order."""
        if self._emb is None:
            raise ValueError("KnnClassifier.predict before fit")
        q = _unit(_vector(query, "query", self._emb.shape[1]), "query")
        sims = self._emb @ q
        k = min(self.k, sims.shape[0])
        nearest = np.argpartition(-sims, k - 1)[:k]
        weights = (1.0 + sims[nearest]) / 2.0
        if float(weights.sum()) <= 0.0:  # every neighbour exactly opposite: plain vote
            weights = np.ones_like(weights)
        totals = np.bincount(self._labels[nearest], weights=weights, minlength=len(self.classes))
        shares = totals / totals.sum()
        label = self.classes[int(np.argmax(shares))]
        return label, {c: float(s) for c, s in zip(self.classes, shares, strict=True)}
