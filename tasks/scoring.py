"""The paper's success criteria for the sliding tasks, from ground truth only.

- Anomaly detection and feature search (paper V-A): a trial succeeds when the robot *stops* (the
  policy confirmed) at a reading whose tactile view contains a target feature: ground truth's
  ``features_under`` of the true tactile pose, over the sensor's footprint (12 mm along tool x,
  16 mm along tool y on a DIGIT), includes one of the setup's targets. Running off the end of
  the path is a failure.
- Edge following: "the distance successfully traveled without losing contact" with the feature,
  as a share of what there was to follow. Contact with the feature is lost once
  ``lost_readings`` readings in a row have a footprint that touches no part of it; progress is
  the arc length, along the feature's centreline, of the projection of the readings up to the
  last touching one before that, measured from the start's projection in the direction to follow;
  the share divides it by the centreline's length from the start to its end.

The centreline comes from the setup (:class:`~tasks.sliding.FeatureRef.line`), which is what an
experimenter measures on a real rig; whether the footprint touches the feature comes from
:class:`~hardware.base.GroundTruth`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from hardware.base import GroundTruth
from schemas.geometry import Pose
from tasks.sliding import FeatureRef, Point, Reading, SlideRecord, footprint_m

LOST_READINGS = 3  # "more than a couple of readings" off the feature


def touches(
    truth: GroundTruth, pose: Pose, footprint: tuple[float, float], targets: Sequence[FeatureRef]
) -> bool:
    """Whether the footprint at ``pose`` covers any part of any target."""
    hits = truth.features_under(pose, footprint[0], footprint[1])
    return any(t.matches(h) for h in hits for t in targets)


def stopped_on_target(
    truth: GroundTruth | None, record: SlideRecord, targets: Sequence[FeatureRef]
) -> bool | None:
    """The anomaly / search criterion; None without ground truth or targets to score against."""
    last = record.last
    if truth is None or not targets or last is None or last.true_pose is None:
        return None
    if record.stop_reason != "policy":
        return False
    return touches(truth, last.true_pose, record.footprint, targets)


# --- following --------------------------------------------------------------------------------


def project_to_line(points: npt.ArrayLike, line: Sequence[Point]) -> npt.NDArray[np.float64]:
    """Arc length along ``line`` of each point's nearest point on it, metres."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    v = np.asarray(line, dtype=np.float64)
    if v.shape[0] < 2:
        raise ValueError("a centreline needs at least two points")
    a, b = v[:-1], v[1:]
    seg = b - a
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])[:-1]
    rel = p[:, None, :] - a[None, :, :]
    t = np.clip((rel * seg[None]).sum(-1) / np.maximum(seg_len**2, 1e-18)[None], 0.0, 1.0)
    nearest = a[None] + t[..., None] * seg[None]
    dist = np.hypot(*(p[:, None, :] - nearest).transpose(2, 0, 1))
    best = np.argmin(dist, axis=1)
    rows = np.arange(p.shape[0])
    out: npt.NDArray[np.float64] = cum[best] + t[rows, best] * seg_len[best]
    return out


def line_length(line: Sequence[Point]) -> float:
    v = np.asarray(line, dtype=np.float64)
    return float(np.hypot(*np.diff(v, axis=0).T).sum()) if v.shape[0] > 1 else 0.0


def contact_prefix(touching: Sequence[bool], lost_readings: int = LOST_READINGS) -> int:
    """How many readings count: up to the last touching one before ``lost_readings`` misses in
    a row (all of them if contact is never lost that long). 0 if the first readings miss."""
    misses = 0
    last_touch = -1
    for i, on in enumerate(touching):
        if on:
            misses, last_touch = 0, i
        else:
            misses += 1
            if misses >= lost_readings:
                break
    return last_touch + 1


def followed_share(
    start: Point,
    trajectory: Sequence[Point],
    touching: Sequence[bool],
    line: Sequence[Point],
    lost_readings: int = LOST_READINGS,
) -> tuple[float, float]:
    """(distance followed in metres, share of the line from the start to its end).

    ``line`` runs in the direction to follow (the setup orients it so)."""
    total = line_length(line)
    s_start = float(project_to_line([start], line)[0])
    available = total - s_start
    n = contact_prefix(touching, lost_readings)
    if n == 0 or available <= 0:
        return 0.0, 0.0
    s = project_to_line(trajectory[:n], line)
    followed = max(0.0, float(s.max()) - s_start)
    return followed, min(1.0, followed / available)


class FollowMonitor:
    """The experimenter's stop rule for a following trial: stop once contact with the feature
    is lost (``lost_readings`` misses in a row) or the sensor is within ``end_margin_m`` of the
    feature's end. Ground truth only; a rig without it runs to the distance limit."""

    def __init__(
        self,
        truth: GroundTruth,
        target: FeatureRef,
        lost_readings: int = LOST_READINGS,
        end_margin_m: float = 0.003,
    ) -> None:
        self.truth = truth
        self.target = target
        self.lost_readings = lost_readings
        self.end_s = line_length(target.line) - end_margin_m
        self.misses = 0
        self.reached_end = False

    def __call__(self, reading: Reading) -> bool:
        pose = self.truth.true_tactile_pose()
        if touches(self.truth, pose, footprint_m(reading.frame), [self.target]):
            self.misses = 0
            if float(project_to_line([(pose.x, pose.y)], self.target.line)[0]) >= self.end_s:
                self.reached_end = True
                return True
            return False
        self.misses += 1
        return self.misses >= self.lost_readings
