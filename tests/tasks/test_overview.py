"""The stitched overview on the real sim rig: it shows what the camera sees, where it sees it."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from hardware.registry import Rig
from hardware.sim.world import SimWorld
from schemas.geometry import Pose
from tasks.motion import imaging_height
from tasks.overview import Overview, capture_rig_overview, tile_centres
from tasks.scene import make_scene_rig

MM = 0.125


@pytest.fixture
def rig() -> Iterator[Rig]:
    with make_scene_rig("towels", 5) as r:
        yield r


def _corner(rig: Rig) -> tuple[float, float]:
    world = rig.capabilities.extras["sim_world"]
    assert isinstance(world, SimWorld)
    corner = next(f for f in world.surface.features if f.kind == "towel_corner")
    return corner.x, corner.y


def _direct(rig: Rig, x: float, y: float) -> np.ndarray:
    """The central 16 mm of a camera frame taken with the camera over (x, y)."""
    h = imaging_height(rig)
    target = rig.config.mount.tactile_pose_for_camera(Pose(x=x, y=y, z=h))
    rig.arm.move_to(target.with_z(h), 0.25, 1.2)
    return rig.camera.read().image[64:192, 64:192].astype(np.float32)


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.corrcoef(a.ravel(), b.ravel())[0, 1])


def test_overview_crops_match_direct_frames_and_are_north_up(rig: Rig) -> None:
    cx, cy = _corner(rig)
    ov = capture_rig_overview(rig, (cx - 0.03, cx + 0.03, cy - 0.03, cy + 0.03), MM)
    assert ov.image.shape == (480, 480) and ov.image.dtype == np.uint8
    assert ov.tiles == len(tile_centres(ov.region, 0.016)) == 16
    # points off-centre in every direction and straddling tile borders
    for dx, dy in ((0.006, -0.011), (-0.013, 0.009), (0.0, 0.0), (0.009, 0.012)):
        direct = _direct(rig, cx + dx, cy + dy)
        again = _direct(rig, cx + dx, cy + dy)
        crop = ov.crop(cx + dx, cy + dy, 0.016).astype(np.float32)
        ceiling = _corr(direct, again)  # two frames of the same spot differ by sensor noise
        assert _corr(direct, crop) > 0.95 * ceiling
        # a flipped or mirrored overview would not match
        assert _corr(direct, np.flipud(crop)) < _corr(direct, crop) - 0.2
        assert _corr(direct, np.fliplr(crop)) < _corr(direct, crop) - 0.2


def test_overview_has_no_seams_on_plain_cloth(rig: Rig) -> None:
    cx, cy = _corner(rig)
    # well away from the towel: the base cloth only, 4 x 4 tiles
    ov = capture_rig_overview(rig, (cx - 0.1, cx - 0.036, cy - 0.1, cy - 0.036), MM)
    img = ov.image.astype(np.float32)
    col_means = img.mean(axis=0)
    jumps = np.abs(np.diff(col_means))
    seams = [round(ov.to_pixel(x + 0.008, cy)[0]) for x, _ in ov.tile_centres[:3]]
    assert max(jumps[s] for s in seams) < 4 * np.median(jumps) + 0.5


def test_pixel_world_round_trip_and_orientation() -> None:
    ov = Overview(np.zeros((40, 80), np.uint8), 0.25, (0.1, 0.12, 0.2, 0.21))
    assert ov.to_pixel(0.1, 0.21) == pytest.approx((-0.5, -0.5))  # top-left corner
    col, row = ov.to_pixel(0.1 + 0.000125, 0.21 - 0.000125)  # first pixel's centre
    assert (col, row) == pytest.approx((0.0, 0.0), abs=1e-9)
    # north-up: larger y is a smaller row; larger x a larger column
    assert ov.to_pixel(0.11, 0.209)[1] < ov.to_pixel(0.11, 0.201)[1]
    assert ov.to_pixel(0.119, 0.205)[0] > ov.to_pixel(0.101, 0.205)[0]
    for x, y in ((0.1, 0.2), (0.1137, 0.2043), (0.12, 0.21)):
        assert ov.to_world(*ov.to_pixel(x, y)) == pytest.approx((x, y), abs=1e-12)
    assert ov.crop(0.11, 0.205, 0.004).shape == (16, 16)


def test_tiles_cover_the_region_north_row_first() -> None:
    centres = tile_centres((0.0, 0.05, 0.0, 0.03), 0.016)
    assert len(centres) == 4 * 2
    xs = sorted({round(x, 6) for x, _ in centres})
    assert xs[0] - 0.008 <= 0.0 and xs[-1] + 0.008 >= 0.05
    assert centres[0][1] > centres[-1][1]  # north first
    assert centres[3][0] == centres[4][0]  # serpentine: no long return move
