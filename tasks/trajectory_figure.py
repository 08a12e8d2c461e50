"""The trajectory figure of one sliding run: where the sensor went, over what, and what it said.

Background: a stitched top-down camera overview (:mod:`tasks.overview`) of the region around the
path, taken by the rig after the slide (so the figure shows the surface the run met, as a
person looking at the table would). Drawn on it (OpenCV, no plotting library):

- the target feature from the setup's ground truth, outlined in yellow (its centreline too);
- the planned path (thin grey) and the trajectory (one dot per reading, coloured by the
  policy's state: warm-up grey, normal cyan, candidate orange, confirmed red, rejected blue,
  following green, no contact magenta);
- the start (green ring), the stop (red cross) and the tactile footprint at the stop (red box).

North-up like the overview: image right is workspace +x, image up is workspace +y.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

from hardware.registry import Rig
from tasks.overview import Overview, Region, capture_rig_overview
from tasks.sliding import Point, SlideRecord, TaskSetup

U8 = npt.NDArray[np.uint8]

# BGR, for cv2
STATE_COLOURS: dict[str, tuple[int, int, int]] = {
    "warmup": (160, 160, 160),
    "normal": (255, 255, 0),
    "candidate": (0, 165, 255),
    "confirmed": (0, 0, 255),
    "rejected": (255, 80, 0),
    "follow": (0, 220, 0),
    "no_contact": (255, 0, 255),
}
TARGET_COLOUR = (0, 255, 255)
PATH_COLOUR = (120, 120, 120)
START_COLOUR = (0, 200, 0)
STOP_COLOUR = (0, 0, 255)
MARGIN_M = 0.015
MAX_SIDE_M = 0.25  # a runaway slide still gets a figure of bounded cost


def figure_region(record: SlideRecord, setup: TaskSetup, margin: float = MARGIN_M) -> Region:
    """The trajectory's and the planned path's bounding box plus ``margin``, at most
    ``MAX_SIDE_M`` a side (centred on the trajectory)."""
    pts = np.array([setup.start, *setup.path, *record.trajectory], dtype=np.float64)
    lo, hi = pts.min(axis=0) - margin, pts.max(axis=0) + margin
    centre = (lo + hi) / 2
    half = np.minimum((hi - lo) / 2, MAX_SIDE_M / 2)
    half = np.maximum(half, 0.016)
    return (
        float(centre[0] - half[0]),
        float(centre[0] + half[0]),
        float(centre[1] - half[1]),
        float(centre[1] + half[1]),
    )


def draw_trajectory(
    overview: Overview, record: SlideRecord, setup: TaskSetup, title: str = "", scale: int = 2
) -> U8:
    """The figure as a BGR image (``scale`` times the overview's pixels)."""
    gray = overview.image
    canvas = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
    canvas = cv2.resize(
        canvas, (gray.shape[1] * scale, gray.shape[0] * scale), interpolation=cv2.INTER_LINEAR
    )

    def px(p: Point) -> tuple[int, int]:
        col, row = overview.to_pixel(p[0], p[1])
        return round((col + 0.5) * scale - 0.5), round((row + 0.5) * scale - 0.5)

    def poly(points: list[Point]) -> npt.NDArray[np.int32]:
        return np.array([px(p) for p in points], dtype=np.int32).reshape(-1, 1, 2)

    for target in setup.targets:
        if len(target.outline) >= 3:
            cv2.polylines(canvas, [poly(target.outline)], True, TARGET_COLOUR, 1, cv2.LINE_AA)
        if len(target.line) >= 2:
            cv2.polylines(canvas, [poly(target.line)], False, TARGET_COLOUR, 1, cv2.LINE_AA)
    planned = [setup.start, *setup.path]
    if len(planned) >= 2:
        cv2.polylines(canvas, [poly(planned)], False, PATH_COLOUR, 1, cv2.LINE_AA)
    trajectory = record.trajectory
    if len(trajectory) >= 2:
        cv2.polylines(canvas, [poly(trajectory)], False, (200, 200, 200), 1, cv2.LINE_AA)
    for reading in record.readings:
        colour = STATE_COLOURS.get(reading.state, (255, 255, 255))
        cv2.circle(canvas, px((reading.x, reading.y)), max(1, scale), colour, -1, cv2.LINE_AA)
    cv2.circle(canvas, px(setup.start), 4 * scale, START_COLOUR, 2, cv2.LINE_AA)
    last = record.last
    if last is not None:
        stop = (last.x, last.y)
        cv2.drawMarker(canvas, px(stop), STOP_COLOUR, cv2.MARKER_TILTED_CROSS, 8 * scale, 2)
        w, h = record.footprint
        c, s = math.cos(setup.yaw), math.sin(setup.yaw)
        corners = [
            (stop[0] + c * u - s * v, stop[1] + s * u + c * v)
            for u, v in ((w / 2, h / 2), (-w / 2, h / 2), (-w / 2, -h / 2), (w / 2, -h / 2))
        ]
        cv2.polylines(canvas, [poly(corners)], True, STOP_COLOUR, 1, cv2.LINE_AA)
    if title:
        (text_w, _), _ = cv2.getTextSize(title, cv2.FONT_HERSHEY_SIMPLEX, 0.45, 1)
        if text_w + 8 > canvas.shape[1]:  # a narrow region: widen the canvas for the title
            pad = np.zeros((canvas.shape[0], text_w + 8 - canvas.shape[1], 3), np.uint8)
            canvas = np.concatenate([canvas, pad], axis=1)
        band = np.zeros((22, canvas.shape[1], 3), np.uint8)
        cv2.putText(band, title, (4, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1)
        canvas = np.concatenate([band, canvas], axis=0)
    out: U8 = np.ascontiguousarray(canvas, dtype=np.uint8)
    return out


def write_png(image: U8, path: Path) -> Path:
    ok, data = cv2.imencode(".png", image)
    if not ok:  # pragma: no cover - encoding a uint8 BGR image does not fail
        raise RuntimeError(f"could not encode {path}")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data.tobytes())
    return path


def write_trajectory_figure(
    rig: Rig,
    record: SlideRecord,
    setup: TaskSetup,
    path: Path,
    title: str = "",
    mm_per_px: float = 0.25,
) -> Path:
    """Capture the overview of the run's region with the rig's camera, draw, write a PNG."""
    overview = capture_rig_overview(rig, figure_region(record, setup), mm_per_px=mm_per_px)
    return write_png(draw_trajectory(overview, record, setup, title), path)
