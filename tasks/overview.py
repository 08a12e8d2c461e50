"""A top-down grayscale image of a whole region, stitched from close-up camera frames.

The contact localiser needs "a visual image of the entire workspace" (the paper's visual map),
but the rig's camera sees only a 32 mm square. So the arm carries the camera over a grid of
tiles and the frames are stitched:

- The tile step (16 mm by default) is smaller than the view and only the central ``use_m``
  (20 mm) of each frame is used: the centre is the least vignetted and the sharpest, and the
  4 mm of overlap between neighbours is cross-faded with linear (feathered) weights, so the
  stitch shows no hard seam where two exposures differ slightly.
- Vignetting is radial and the same in every frame of a round, so with enough tiles (at least
  ``FLAT_FIELD_MIN_TILES``) it is estimated from the mean of all frames, fitted as an even
  polynomial of the radius (content averages out, only the lens falloff is left), and divided
  out. With fewer tiles the mean is mostly content, so it is not attempted.
- Frames are area-downscaled to the overview's scale before the (sub-pixel, affine) placement,
  so a coarser overview does not alias.

Orientation: **north-up**. Row 0 is the region's top edge ``y1`` (rows grow along world -y),
column 0 its left edge ``x0`` (columns grow along world +x), the way the camera's images run at
yaw 0 (columns along tool +x, rows along tool -y). Pixel coordinates are continuous with integer
values at pixel centres (OpenCV's convention): pixel (0, 0)'s centre is
(x0 + s/2, y1 - s/2) with s the pixel pitch.

Only :class:`~hardware.base.Arm` and :class:`~hardware.base.Camera` calls are used, so the same
routine runs on the sim and on a real rig. The camera's placement comes from the measured arm
pose and the calibrated mount, as in the collector.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import cv2
import numpy as np
import numpy.typing as npt

from hardware.base import Arm, Camera
from hardware.registry import Rig
from schemas.geometry import MountOffset, Pose
from tasks.motion import CAMERA_SETTLE_S, imaging_height

U8 = npt.NDArray[np.uint8]
F32 = npt.NDArray[np.float32]
Region = tuple[float, float, float, float]  # x0, x1, y0, y1 in metres

# Let the arm's vibration die out before each exposure (as the collector does).
FLAT_FIELD_MIN_TILES = 9
DEFAULT_STEP_M = 0.016
DEFAULT_USE_M = 0.020


@dataclass(frozen=True)
class Overview:
    """A stitched north-up grayscale image of ``region`` at ``mm_per_px``."""

    image: U8
    mm_per_px: float
    region: Region
    tiles: int = 0
    robot_s: float = 0.0  # rig-clock time of the capture
    wall_s: float = 0.0  # computer time of the capture (sim rendering included)
    tile_centres: list[tuple[float, float]] = field(default_factory=list)

    @property
    def pitch_m(self) -> float:
        return self.mm_per_px / 1000.0

    def to_pixel(self, x: float, y: float) -> tuple[float, float]:
        """(col, row) of world (x, y); integers are pixel centres."""
        x0, _, _, y1 = self.region
        return (x - x0) / self.pitch_m - 0.5, (y1 - y) / self.pitch_m - 0.5

    def to_world(self, col: float, row: float) -> tuple[float, float]:
        """World (x, y) of pixel coordinates (col, row): the inverse of :meth:`to_pixel`."""
        x0, _, _, y1 = self.region
        return x0 + (col + 0.5) * self.pitch_m, y1 - (row + 0.5) * self.pitch_m

    def crop(self, x: float, y: float, side_m: float) -> U8:
        """A north-up square of side ``side_m`` centred on (x, y), at the overview's scale.

        Sub-pixel accurate; beyond the overview's border the edge pixels are repeated.
        """
        n = max(1, round(side_m / self.pitch_m))
        col, row = self.to_pixel(x, y)
        out = cv2.getRectSubPix(self.image, (n, n), (float(col), float(row)))
        return np.asarray(out, dtype=np.uint8)


def tile_centres(region: Region, step_m: float) -> list[tuple[float, float]]:
    """Camera centres covering ``region``: a grid centred on it, visited in serpentine order."""
    x0, x1, y0, y1 = region
    nx = max(1, math.ceil((x1 - x0) / step_m - 1e-9))
    ny = max(1, math.ceil((y1 - y0) / step_m - 1e-9))
    mx, my = (x0 + x1) / 2, (y0 + y1) / 2
    xs = [mx + (i - (nx - 1) / 2) * step_m for i in range(nx)]
    out = []
    for j in range(ny):
        y = my - (j - (ny - 1) / 2) * step_m  # north row first
        row = xs if j % 2 == 0 else xs[::-1]
        out += [(x, y) for x in row]
    return out


def capture_overview(
    arm: Arm,
    camera: Camera,
    region: Region,
    *,
    mount: MountOffset,
    height: float,
    mm_per_px: float = 0.25,
    step_m: float = DEFAULT_STEP_M,
    use_m: float = DEFAULT_USE_M,
    speed: float = 0.25,
    accel: float = 1.2,
    flat_field: bool = True,
) -> Overview:
    """Move the camera over ``region`` (x0, x1, y0, y1, metres) and stitch its frames.

    ``height`` is the TCP height while imaging (see :func:`imaging_height`); the arm first rises
    to it where it is, so it never crosses the surface low. The camera looks straight down at
    yaw 0, so frames are north-up as the overview is.
    """
    x0, x1, y0, y1 = region
    if not (x1 > x0 and y1 > y0):
        raise ValueError(f"region {region} must have x1 > x0 and y1 > y0")
    if not 0 < step_m < use_m:
        raise ValueError(f"tile step {step_m} m must be positive and below the used {use_m} m")
    started_wall, started_ns = time.perf_counter(), arm.now_ns()
    here = arm.pose()
    if here.z < height:
        arm.move_to(here.with_z(height), min(speed, 0.1), accel)
    centres = tile_centres(region, step_m)
    frames: list[tuple[U8, float, Pose]] = []
    for cx, cy in centres:
        target = mount.tactile_pose_for_camera(Pose(x=cx, y=cy, z=height - mount.dz, yaw=0.0))
        arm.move_to(target.with_z(height), speed, accel)
        arm.wait(CAMERA_SETTLE_S)
        frame = camera.read()
        frames.append((frame.image, frame.mm_per_px, mount.camera_pose_for_tactile(arm.pose())))
    image = stitch(frames, region, mm_per_px, step_m, use_m, flat_field)
    return Overview(
        image=image,
        mm_per_px=mm_per_px,
        region=region,
        tiles=len(frames),
        robot_s=(arm.now_ns() - started_ns) / 1e9,
        wall_s=time.perf_counter() - started_wall,
        tile_centres=centres,
    )


def capture_rig_overview(rig: Rig, region: Region, mm_per_px: float = 0.25) -> Overview:
    """:func:`capture_overview` with the rig's calibrated mount, imaging height and limits."""
    motion = rig.config.motion
    return capture_overview(
        rig.arm,
        rig.camera,
        region,
        mount=rig.config.mount,
        height=imaging_height(rig),
        mm_per_px=mm_per_px,
        speed=motion.travel_speed,
        accel=motion.travel_accel,
    )


# --- stitching --------------------------------------------------------------------------------


def _downscale(image: U8, frame_mm: float, out_mm: float) -> tuple[F32, float]:
    """Area-average a frame to about the output pitch (so placement does not alias)."""
    img = image.astype(np.float32)
    ratio = out_mm / frame_mm
    if ratio <= 1.25:
        return img, frame_mm
    h, w = img.shape[:2]
    nw, nh = max(1, round(w / ratio)), max(1, round(h / ratio))
    small = np.asarray(cv2.resize(img, (nw, nh), interpolation=cv2.INTER_AREA), np.float32)
    return small, frame_mm * w / nw


def _radial2(shape: tuple[int, ...]) -> F32:
    """Squared radius from the image centre, 1 at the corners (as lens falloff is modelled)."""
    h, w = shape[:2]
    c = (np.arange(w, dtype=np.float32) - np.float32((w - 1) / 2)) / np.float32(w / 2)
    r = (np.arange(h, dtype=np.float32) - np.float32((h - 1) / 2)) / np.float32(h / 2)
    out: F32 = ((c[None, :] ** 2 + r[:, None] ** 2) / np.float32(2.0)).astype(np.float32)
    return out


def flat_field_gain(frames: list[F32]) -> F32:
    """Per-pixel falloff (1 at the centre) fitted to the mean frame as 1 + a r^2 + b r^4.

    An even polynomial of the radius can only represent radially symmetric shading, so scene
    content (which differs tile by tile and mostly averages out) leaks in very little.
    """
    mean: F32 = np.mean(np.stack(frames), axis=0).astype(np.float32)
    r2 = _radial2(mean.shape)
    design = np.stack([np.ones_like(r2), r2, r2 * r2], -1).reshape(-1, 3).astype(np.float64)
    coef, *_ = np.linalg.lstsq(design, mean.reshape(-1).astype(np.float64), rcond=None)
    if coef[0] <= 1e-6:
        return np.ones_like(mean)
    gain = 1.0 + (float(coef[1]) * r2 + float(coef[2]) * r2 * r2) / float(coef[0])
    out: F32 = np.clip(gain, 0.3, 1.5).astype(np.float32)
    return out


def stitch(
    frames: list[tuple[U8, float, Pose]],
    region: Region,
    mm_per_px: float,
    step_m: float = DEFAULT_STEP_M,
    use_m: float = DEFAULT_USE_M,
    flat_field: bool = True,
) -> U8:
    """Place each frame's central ``use_m`` square into the north-up canvas, cross-faded.

    ``frames`` are (image, mm per px, camera pose); a frame's pixel (c, r) sees tool offset
    u = (c - (w-1)/2) * p along tool x and v = ((h-1)/2 - r) * p along tool y.
    """
    x0, x1, y0, y1 = region
    s = mm_per_px / 1000.0
    width, height = max(1, round((x1 - x0) / s)), max(1, round((y1 - y0) / s))
    acc = np.zeros((height, width), np.float64)
    wsum = np.zeros((height, width), np.float64)
    scaled = [_downscale(img, mm, mm_per_px) for img, mm, _ in frames]
    gain: F32 | None = None
    if flat_field and len(frames) >= FLAT_FIELD_MIN_TILES:
        shapes = {img.shape for img, _ in scaled}
        if len(shapes) == 1:
            gain = flat_field_gain([img for img, _ in scaled])
    half_use = use_m / 2
    overlap = use_m - step_m
    for (img, p_mm), (_, _, pose) in zip(scaled, frames, strict=True):
        if gain is not None:
            img = img / gain
        p = p_mm / 1000.0
        fh, fw = img.shape[:2]
        # the canvas window this tile may write (its used square), clipped to the canvas
        c0 = max(0, math.floor((pose.x - half_use - x0) / s))
        c1 = min(width, math.ceil((pose.x + half_use - x0) / s))
        r0 = max(0, math.floor((y1 - (pose.y + half_use)) / s))
        r1 = min(height, math.ceil((y1 - (pose.y - half_use)) / s))
        if c1 <= c0 or r1 <= r0:
            continue
        # canvas pixel (c, r) -> world -> tool (u, v) -> frame pixel, as one affine map
        cos, sin = math.cos(pose.yaw), math.sin(pose.yaw)
        # world offset of canvas pixel (c0 + i, r0 + j) from the camera centre
        ox = x0 + (c0 + 0.5) * s - pose.x
        oy = y1 - (r0 + 0.5) * s - pose.y
        # u = cos*dx + sin*dy, v = -sin*dx + cos*dy with dx = ox + i s, dy = oy - j s
        fc = (fw - 1) / 2
        fr = (fh - 1) / 2
        matrix = np.array(
            [
                [cos * s / p, -sin * s / p, (cos * ox + sin * oy) / p + fc],
                [sin * s / p, cos * s / p, fr - (-sin * ox + cos * oy) / p],
            ],
            dtype=np.float64,
        )
        patch = cv2.warpAffine(
            img,
            matrix,
            (c1 - c0, r1 - r0),
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_REPLICATE,
        )
        # feathered weight: 1 in the tile's core, falling linearly to 0 at the used edge
        dx = x0 + (np.arange(c0, c1) + 0.5) * s - pose.x
        dy = y1 - (np.arange(r0, r1) + 0.5) * s - pose.y
        wx = np.clip((half_use - np.abs(dx)) / overlap, 0.0, 1.0)
        wy = np.clip((half_use - np.abs(dy)) / overlap, 0.0, 1.0)
        weight = wy[:, None] * wx[None, :]
        acc[r0:r1, c0:c1] += weight * patch
        wsum[r0:r1, c0:c1] += weight
    out = np.where(wsum > 0, acc / np.maximum(wsum, 1e-12), 0.0)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)
