"""The paper's baselines (Section V), on raw tactile images instead of learned embeddings.

- :class:`ImageDiffAnomalyDetector`: anomaly detection with "the same buffer and active
  confirmation technique but using a threshold on the L2 pixel distance between tactile images
  over time".
- :func:`contact_ellipse` and :class:`EllipseFollower`: edge following with PyTouch's contact
  ellipse, "move along the major axis".
- Feature search's baseline is anomaly detection used as a search policy: the runner simply uses
  :class:`tasks.primitives.AnomalyDetector` (it stops on the first distractor).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from tasks.primitives import (
    ConfirmingTrigger,
    Decision,
    FollowCommand,
    NormalWindow,
    wrap_angle,
)

U8 = npt.NDArray[np.uint8]
F32 = npt.NDArray[np.float32]

# --- image-difference anomaly detection -------------------------------------------------------

DIFF_SIZE = (60, 80)  # (width, height): a 240 x 320 DIGIT frame area-averaged 4 x 4
# The score's scale, measured on the sim rig at 20 N sliding 1 mm per reading along the thread
# of the knot_3mm and knot_1mm scenes (seeds 0-2): two no-contact frames differ by 0.010 (sensor
# noise alone); plain thread on cloth scores 0.027-0.045 (one 1 mm scene 0.08 throughout); while
# a 3 mm knot is in view the score rises to 0.055-0.070; a 1 mm knot adds about 0.003, which no
# threshold separates (the paper: the baseline is "insufficiently sensitive" to the small knot).
# 0.05 lies between plain sliding and the 3 mm knot; :meth:`ImageDiffAnomalyDetector.calibrate`
# fits one to a rig's own frames.
DEFAULT_DIFF_THRESHOLD = 0.05


def diff_image(tactile: U8) -> F32:
    """A tactile frame as the baseline compares it: area-averaged to 60 x 80, float in [0, 1].

    Averaging 4 x 4 pixels divides the sensor noise by 4 and makes the distance cost 14 400
    values instead of 230 400; frames of another size are resized to the same grid."""
    img = np.asarray(tactile)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"a tactile image must be (H, W, 3), got shape {img.shape}")
    small = cv2.resize(img.astype(np.float32), DIFF_SIZE, interpolation=cv2.INTER_AREA)
    out: F32 = (small / np.float32(255.0)).astype(np.float32)
    return out


def image_distance(a: F32, b: F32) -> float:
    """RMS difference per pixel and channel of two :func:`diff_image` images (0 to 1)."""
    return float(np.sqrt(np.mean((a - b) ** 2)))


class ImageDiffAnomalyDetector:
    """The L2 baseline: score = median RMS pixel distance (:func:`image_distance`) of the current
    frame to a window of the last ``history`` normal frames; a candidate when it rises above
    ``threshold``, confirmed when the median over ``confirm`` more readings stays above it.

    The window, warm-up, latching and the rule that confirmation readings never enter the window
    are :class:`tasks.primitives.NormalWindow`'s, as for :class:`tasks.primitives.AnomalyDetector`;
    only the score differs (a distance, so it fires above).
    """

    def __init__(
        self, history: int = 40, threshold: float = DEFAULT_DIFF_THRESHOLD, confirm: int = 20
    ) -> None:
        trigger = ConfirmingTrigger(threshold, confirm, fire_below=False)
        self._window = NormalWindow(history, trigger)

    @property
    def history(self) -> int:
        return self._window.history

    @property
    def threshold(self) -> float:
        return self._window.trigger.threshold

    def reset(self) -> None:
        self._window.reset()

    def _score(self, img: F32) -> float:
        if not self._window:
            return 0.0
        stack = self._window.stack()
        per_frame = np.sqrt(np.mean((stack - img[None]) ** 2, axis=(1, 2, 3)))
        return float(np.median(per_frame))

    def update(self, tactile_image: U8) -> Decision:
        img = diff_image(tactile_image)
        return self._window.step(img, self._score(img))

    @staticmethod
    def scores(frames: Iterable[U8], history: int = 40) -> list[float]:
        """Scores of a stream of normal frames after warm-up, every frame entering the window."""
        window: deque[F32] = deque(maxlen=history)
        out = []
        for frame in frames:
            img = diff_image(frame)
            if len(window) == history:
                dists = [image_distance(w, img) for w in window]
                out.append(float(np.median(dists)))
            window.append(img)
        return out

    @classmethod
    def calibrate(
        cls,
        normal_frames: Iterable[U8],
        history: int = 40,
        confirm: int = 20,
        margin: float = 1.5,
    ) -> ImageDiffAnomalyDetector:
        """A detector whose threshold is ``margin`` times the largest score seen while sliding
        over ``normal_frames`` (plain surface, no anomaly): the baseline then never fires on the
        texture it was calibrated on, however sensitive that leaves it. With labelled anomaly
        scores, :func:`tasks.primitives.calibrate_similarity_threshold` fits a tighter one."""
        scores = cls.scores(normal_frames, history)
        if not scores:
            raise ValueError(f"calibration needs more than {history} normal frames")
        return cls(history, margin * max(scores), confirm)


# --- contact ellipse (PyTouch) ----------------------------------------------------------------


@dataclass(frozen=True)
class Ellipse:
    """``cv2.fitEllipse`` of the contact region, in image pixels (x = column, y = row)."""

    centre: tuple[float, float]  # (column, row)
    axes: tuple[float, float]  # full lengths (major, minor), pixels
    angle: float  # cv2's rotation of the fitted box, degrees
    major_axis_direction: float  # radians in [0, pi): atan2(d_row, d_column) of the major axis

    @property
    def tool_direction(self) -> float:
        """The major axis in the tool frame, radians in [0, pi) counter-clockwise from tool +x.

        Image columns run along tool +x and rows along tool -y (``hardware.sim.camera``'s
        pixel grid), so a row step is a -y step: the tool-frame angle is minus the image one."""
        return (-self.major_axis_direction) % math.pi

    @property
    def elongation(self) -> float:
        """1 - minor / major: 0 for a circle (no direction), towards 1 for a line contact."""
        major, minor = self.axes
        return 1.0 - minor / major if major > 0 else 0.0


def _contact_mask(target: npt.ArrayLike, background: npt.ArrayLike, threshold: float) -> U8:
    """PyTouch's ContactArea mask: signed diff, 0.7 on darkening, channel mean, 64 x 64 box
    filter (normalised), threshold, 16 x 16 erode; in float64 throughout, as PyTouch."""
    t = np.asarray(target, dtype=np.float64)
    b = np.asarray(background, dtype=np.float64)
    if t.shape != b.shape or t.ndim != 3:
        raise ValueError(f"target {t.shape} and background {b.shape} must be equal (H, W, C)")
    diff = (t - b) / 255.0 + 0.5
    low = diff < 0.5
    diff[low] = (diff[low] - 0.5) * 0.7 + 0.5
    diff_abs = np.mean(np.abs(diff - 0.5), axis=-1)
    kernel = np.ones((64, 64), np.float64) / (64 * 64)
    blurred = cv2.filter2D(diff_abs, -1, kernel)
    mask = ((np.abs(blurred) > threshold) * 255).astype(np.uint8)
    eroded = cv2.erode(mask, np.ones((16, 16), np.uint8))
    return np.asarray(eroded, dtype=np.uint8)


def contact_ellipse(
    target: U8, background: U8 | F32, threshold: float = 0.04, min_points: int = 100
) -> Ellipse | None:
    """PyTouch's contact ellipse: the first contour (``RETR_LIST``, ``CHAIN_APPROX_SIMPLE``, as
    PyTouch) with more than ``min_points`` points, fitted with ``cv2.fitEllipse``; None when no
    contour qualifies (no contact: PyTouch's real-time mode). ``RETR_LIST`` lists a ring-shaped
    contact's hole before its outline, so there, as in PyTouch, the ellipse is the hole's."""
    mask = _contact_mask(target, background, threshold)
    contours, _ = cv2.findContours(mask, cv2.RETR_LIST, cv2.CHAIN_APPROX_SIMPLE)
    for contour in contours:
        if len(contour) > min_points:
            (cx, cy), (w, h), angle = cv2.fitEllipse(contour)
            # the box's width axis is (cos a, sin a) in (column, row), its height axis is
            # (-sin a, cos a); the major axis is whichever is longer (cv2 normally makes it h)
            a = math.radians(angle)
            if h >= w:
                direction = math.atan2(math.cos(a), -math.sin(a))
                axes = (float(h), float(w))
            else:
                direction = math.atan2(math.sin(a), math.cos(a))
                axes = (float(w), float(h))
            return Ellipse((float(cx), float(cy)), axes, float(angle), direction % math.pi)
    return None


class EllipseFollower:
    """The edge-following baseline: move along the contact ellipse's major axis.

    The axis gives a direction up to sign; the sign nearest the previous heading is kept (the
    first reading is compared with ``initial_heading``). No smoothing and no centering: the
    paper's baseline is "move along the major axis". :meth:`update` returns None when the
    ellipse finds no contact, which the runner treats as contact lost.
    ``confidence`` is the ellipse's elongation (0 for a round blob, which has no direction).
    """

    def __init__(
        self, initial_heading: float = 0.0, threshold: float = 0.04, min_points: int = 100
    ) -> None:
        self.heading = wrap_angle(initial_heading)
        self.threshold = threshold
        self.min_points = min_points
        self.last_ellipse: Ellipse | None = None

    def update(self, tactile_image: U8, background: U8 | F32) -> FollowCommand | None:
        ellipse = contact_ellipse(tactile_image, background, self.threshold, self.min_points)
        self.last_ellipse = ellipse
        if ellipse is None:
            return None
        axis = ellipse.tool_direction
        ahead = min((axis, axis + math.pi), key=lambda a: abs(wrap_angle(a - self.heading)))
        self.heading = wrap_angle(ahead)
        return FollowCommand(self.heading, 0.0, ellipse.elongation, self.heading)
