"""Thresholds from the checkpoint's own validation data, beside the paper's fixed values.

The paper names threshold sensitivity as its main limitation: m1 = 0.3 and m2 = 0.6 were set
for its networks, and a cosine similarity of 0.3 means something different in another latent
space. Calibration reads the held-out rounds of the dataset version the checkpoint was trained
on (its manifest names it) and embeds them with the checkpoint:

- anomaly m1: for every held-out pair, the median cosine similarity of its tactile embedding to
  the 40 (|B_h|) spatially nearest pairs of the same round, i.e. the statistic the detector
  computes while sliding, with the neighbourhood standing in for the window. m1 is its
  ``anomaly_quantile`` (5 %) quantile: a reading is a candidate when it is less like its
  surroundings than 95 % of the checkpoint's validation pairs are like theirs.
- search m2: per query, the original code's adaptive rule (the best similarity of reference
  tactile embeddings to the query, minus 0.2), with the held-out tactile embeddings as the
  reference set; :attr:`Calibration.reference_tactile` is what ``run_search`` takes.

Nothing here looks at the task scenes or their ground truth: the thresholds are fixed before any
trial runs.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt

from tasks.checkpoint_data import checkpoint_split
from tasks.errors import TaskError
from tasks.perception import Perception

F32 = npt.NDArray[np.float32]

ANOMALY_QUANTILE = 0.05
WINDOW = 40


@dataclass
class Calibration:
    dataset_version: str
    pairs: int
    anomaly_threshold: float
    anomaly_scores: F32 = field(repr=False)  # per held-out pair: median similarity to its window
    reference_tactile: F32 = field(repr=False)  # (N, d) held-out tactile embeddings
    rule: str = ""

    def summary(self) -> dict[str, float | int | str]:
        return {
            "dataset_version": self.dataset_version,
            "pairs": self.pairs,
            "anomaly_threshold": round(self.anomaly_threshold, 4),
            "anomaly_score_median": round(float(np.median(self.anomaly_scores)), 4),
            "rule": self.rule,
        }


def neighbourhood_scores(embeddings: F32, xy: npt.NDArray[np.float64], window: int) -> F32:
    """Median cosine similarity of each embedding to its ``window`` nearest others (by xy)."""
    n = len(embeddings)
    if n < 2:
        raise TaskError("calibration needs at least two held-out pairs in a round")
    k = min(window, n - 1)
    distance = np.linalg.norm(xy[:, None, :] - xy[None, :, :], axis=-1)
    np.fill_diagonal(distance, np.inf)
    nearest = np.argsort(distance, axis=1)[:, :k]
    similarity = embeddings @ embeddings.T
    picked = np.take_along_axis(similarity, nearest, axis=1)
    return np.asarray(np.median(picked, axis=1), dtype=np.float32)


def calibrate(
    perception: Perception,
    data_dir: Path,
    *,
    quantile: float = ANOMALY_QUANTILE,
    window: int = WINDOW,
) -> Calibration:
    """Calibrated thresholds for ``perception``'s checkpoint from its held-out rounds."""
    found = checkpoint_split(perception.checkpoint.manifest, data_dir)
    manifest, reader, held_out = found.dataset, found.reader, found.indices
    views, rounds, xy = [], [], []
    for index in held_out:
        _, tactile, record = reader.images(index)
        background = reader.no_contact_frame(index) if perception.needs_background else None
        views.append(
            perception.tactile_view(tactile, record.tactile_mm_per_px, background=background)
        )
        rounds.append(record.round)
        xy.append((record.tactile_pose.x, record.tactile_pose.y))
    embeddings = perception.embed_tactile_views(views)
    round_of = np.array(rounds)
    positions = np.array(xy, dtype=np.float64)
    scores = np.zeros(len(held_out), np.float32)
    for r in np.unique(round_of):
        mask = round_of == r
        scores[mask] = neighbourhood_scores(embeddings[mask], positions[mask], window)
    threshold = float(np.quantile(scores, quantile))
    rule = (
        f"m1: {quantile:.0%} quantile of the median similarity to the {window} nearest held-out "
        f"pairs; m2: best held-out tactile similarity to the query - 0.2"
    )
    return Calibration(
        dataset_version=manifest.id,
        pairs=len(held_out),
        anomaly_threshold=threshold,
        anomaly_scores=scores,
        reference_tactile=embeddings,
        rule=rule,
    )
