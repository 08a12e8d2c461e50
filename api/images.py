"""PNG rendering for the page: thumbnails as sent by the loop, and the round's coverage map."""

from __future__ import annotations

import hashlib
import math

import cv2
import numpy as np
import numpy.typing as npt

from collector.board import Coverage

# BGR, because these go straight to cv2; the page's legend uses the same colours
PENDING = (190, 190, 190)
DONE = (80, 175, 40)
SKIPPED = (0, 140, 255)
CURRENT = (220, 90, 20)
BOX = (60, 60, 60)
BACKGROUND = (255, 255, 255)


def encode_png(image: npt.NDArray[np.uint8], *, rgb: bool) -> bytes:
    """PNG bytes of a grayscale or colour frame; ``rgb`` says the channels arrive RGB."""
    bgr = cv2.cvtColor(image, cv2.COLOR_RGB2BGR) if rgb and image.ndim == 3 else image
    ok, buffer = cv2.imencode(".png", np.ascontiguousarray(bgr))
    if not ok:
        raise ValueError(f"cannot encode an image of shape {image.shape} as PNG")
    return bytes(buffer)


def coverage_key(coverage: Coverage) -> str:
    """A short digest of what the coverage image shows, for its ETag."""
    digest = hashlib.blake2b(digest_size=12)
    digest.update(np.asarray(coverage.region, dtype=np.float64).tobytes())
    digest.update(np.ascontiguousarray(coverage.points_xy, dtype=np.float64).tobytes())
    digest.update(np.array(sorted(coverage.done), dtype=np.int64).tobytes())
    digest.update(b"|")
    digest.update(np.array(sorted(coverage.skipped), dtype=np.int64).tobytes())
    digest.update(str(coverage.current).encode())
    return digest.hexdigest()


def render_coverage(coverage: Coverage, size_px: int = 480) -> npt.NDArray[np.uint8]:
    """The region as a box seen from above (y up), each grid point a dot by its fate."""
    x0, x1, y0, y1 = coverage.region
    pad = 12
    scale = (size_px - 2 * pad) / max(x1 - x0, y1 - y0)
    width = round((x1 - x0) * scale) + 2 * pad
    height = round((y1 - y0) * scale) + 2 * pad
    canvas = np.full((height, width, 3), BACKGROUND, dtype=np.uint8)

    def to_px(x: float, y: float) -> tuple[int, int]:
        return round(pad + (x - x0) * scale), round(height - pad - (y - y0) * scale)

    cv2.rectangle(canvas, to_px(x0, y1), to_px(x1, y0), BOX, 2, cv2.LINE_AA)
    points = np.asarray(coverage.points_xy, dtype=np.float64).reshape(-1, 2)
    n = len(points)
    if n == 0:
        return canvas
    # dots about a third of the mean spacing wide, so neighbours never merge
    spacing_px = math.sqrt((x1 - x0) * (y1 - y0) / n) * scale
    radius = max(2, round(0.3 * spacing_px))
    for i, (x, y) in enumerate(points):
        if i in coverage.done:
            colour = DONE
        elif i in coverage.skipped:
            colour = SKIPPED
        else:
            colour = PENDING
        cv2.circle(canvas, to_px(float(x), float(y)), radius, colour, -1, cv2.LINE_AA)
    if coverage.current is not None and 0 <= coverage.current < n:
        x, y = points[coverage.current]
        centre = to_px(float(x), float(y))
        cv2.circle(canvas, centre, radius, CURRENT, -1, cv2.LINE_AA)
        cv2.circle(canvas, centre, radius + 3, CURRENT, 2, cv2.LINE_AA)
    return canvas
