"""Camera and tactile rendering: determinism, background, felt-vs-seen, rotation consistency."""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest

from hardware.sim.camera import render_camera
from hardware.sim.scenes import build_surface, single_object_surface
from hardware.sim.surface import Foam, Strand, Surface
from hardware.sim.world import SimWorld
from schemas.geometry import Pose
from schemas.rig import RigConfig
from schemas.sim import NuisanceConfig, SceneConfig
from tests.hardware.sim.conftest import world_for

QUIET = NuisanceConfig(camera_noise_sigma=0.0, tactile_noise_sigma=0.0)


def _stamp(world: SimWorld, x: float, y: float, force: float = 20.0) -> np.ndarray:
    """Tactile frame with the pad pressed to ``force`` at (x, y); float32 RGB."""
    z = world.pad_height_for_force(x, y, 0.0, force)
    img, f = world.render_tactile(Pose(x=x, y=y, z=z))
    assert abs(f - force) < 0.1
    return img.astype(np.float32)


def _response(world: SimWorld, x: float, y: float) -> float:
    """RMS of frame minus background at 20 N: how strongly the contact shows."""
    diff = _stamp(world, x, y) - world.round.tactile_background
    return float(np.sqrt(np.mean(diff**2)))


def _on(surface: Surface) -> SimWorld:
    world = world_for(nuisance=QUIET)
    world.surface = surface
    world._layout_version += 1
    return world


def test_same_seed_same_images_different_seed_different() -> None:
    def images(seed: int) -> tuple[np.ndarray, np.ndarray]:
        w = world_for("random", seed)
        feat = w.surface.features[0]
        pose = Pose(x=feat.x, y=feat.y, z=0.0, yaw=0.4)
        cam = w.render_camera(w.true_camera_pose(pose))
        z = w.pad_height_for_force(pose.x, pose.y, pose.yaw, 20.0)
        tac, _ = w.render_tactile(pose.with_z(z))
        return cam, tac

    a, b, c = images(5), images(5), images(6)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert not np.array_equal(a[0], c[0]) and not np.array_equal(a[1], c[1])


def test_random_preset_has_5_to_15_objects_and_is_reproducible() -> None:
    for seed in range(4):
        s1 = build_surface(SceneConfig(preset="random", seed=seed))
        s2 = build_surface(SceneConfig(preset="random", seed=seed))
        assert 5 <= len({o.id for o in s1.objects}) <= 16  # black thread adds its cloth
        assert s1.description == s2.description


def test_no_contact_is_the_background_within_noise() -> None:
    w = world_for("random", 2)
    img, force = w.render_tactile(Pose(x=0.25, y=0.25, z=0.05))
    assert force == 0.0
    diff = img.astype(np.float32) - w.round.tactile_background
    assert abs(float(diff.mean())) < 0.5
    assert 2.2 < float(diff.std()) < 2.8  # the configured RMS of 2.5, a real DIGIT's
    # coloured like a real DIGIT's noise: green quietest, green anticorrelated with red
    per_channel = diff.reshape(-1, 3).std(axis=0)
    assert per_channel[1] < per_channel[0] and per_channel[1] < per_channel[2]
    assert np.corrcoef(diff[..., 0].ravel(), diff[..., 1].ravel())[0, 1] < -0.1
    # and the background itself looks like a DIGIT's: mean about (99, 105, 99) RGB
    mean = w.round.tactile_background.reshape(-1, 3).mean(axis=0)
    assert np.all(np.abs(mean - np.array([99, 105, 99])) < 10)


def test_3mm_knot_stronger_than_1mm_knot() -> None:
    """Same thread, same 20 N: the 3 mm knot changes the frame more than the 1 mm knot.

    Measured two ways: frame minus background within 2.5 mm of the knot, and frame minus the
    frame of the same thread without its knot (the knot's own effect, what an anomaly detector
    sees). The whole-frame L2 is not used: the gel saturates under both knots and the cloth
    texture elsewhere dominates it.
    """
    local, effect = {}, {}
    rr, cc = np.mgrid[0:320, 0:240]
    disc = (rr - 159.5) ** 2 + (cc - 119.5) ** 2 < 50**2
    for kind in ("knot_1mm", "knot_3mm"):
        surface, (x, y) = single_object_surface(kind, seed=3)
        w = _on(surface)
        img = _stamp(w, x, y)
        local[kind] = float(np.sqrt(np.mean((img - w.round.tactile_background)[disc] ** 2)))
        strand = next(o for o in surface.objects if isinstance(o, Strand))
        bare = [dataclasses.replace(o, knots=()) if o is strand else o for o in surface.objects]
        plain = _stamp(_on(Surface(surface.size_m, surface.base, bare)), x, y)
        effect[kind] = float(np.sqrt(np.mean((img - plain) ** 2)))
    assert local["knot_3mm"] > 1.05 * local["knot_1mm"]
    assert effect["knot_3mm"] > 1.5 * effect["knot_1mm"]


def test_hidden_nut_felt_not_seen() -> None:
    surface, (x, y) = single_object_surface("nut", seed=1)
    foam = next(o for o in surface.objects if isinstance(o, Foam))
    no_nut = dataclasses.replace(foam, nut_height=0.0)
    plain = Surface(surface.size_m, surface.base, [no_nut])
    w_nut, w_plain = _on(surface), _on(plain)
    tac_diff = _stamp(w_nut, x, y) - _stamp(w_plain, x, y)
    rms = float(np.sqrt(np.mean(tac_diff**2)))
    assert rms > 2.0 * 7.0 / math.sqrt(10)  # well above noise averaged over a frame's lobes
    assert float(np.abs(tac_diff).max()) > 3 * 7.0  # locally far beyond the sensor noise
    nz = w_nut.round.camera
    cam_a = render_camera(surface, x, y, 0.0, nz, None).astype(np.int16)
    cam_b = render_camera(plain, x, y, 0.0, nz, None).astype(np.int16)
    assert int(np.abs(cam_a - cam_b).max()) <= 1  # invisible: identical up to rounding


def test_black_thread_felt_hardly_seen_print_seen_not_felt() -> None:
    dark, (xd, yd) = single_object_surface("black_thread", seed=2)
    light, (xl, yl) = single_object_surface("thread", seed=2)
    printed, (xp, yp) = single_object_surface("print", seed=2)
    w = world_for(nuisance=QUIET)
    nz = w.round.camera

    def cam_contrast(s: Surface, x: float, y: float) -> float:
        img = render_camera(s, x, y, 0.0, nz, None).astype(np.float32)
        return float(np.percentile(img, 99) - np.percentile(img, 1))

    # camera: black on black is low contrast, a black thread on light cloth is not
    assert cam_contrast(dark, xd, yd) < 0.25 * cam_contrast(light, xl, yl)
    # tactile: the black thread is felt as clearly as the other thread
    assert _response(_on(dark), xd, yd) > 0.6 * _response(_on(light), xl, yl)
    # print: strongly visible, but the tactile image is that of the plain cloth beneath
    plain = Surface(printed.size_m, printed.base, [printed.objects[0]])
    assert cam_contrast(printed, xp, yp) > 2.0 * cam_contrast(plain, xp, yp)
    t_print = _stamp(_on(printed), xp, yp)
    t_plain = _stamp(_on(plain), xp, yp)
    assert float(np.abs(t_print - t_plain).max()) < 1.0


@pytest.mark.parametrize("yaw_deg", [30.0, 125.0])
def test_camera_yaw_matches_rotated_yaw0(yaw_deg: float) -> None:
    """Tolerance: mean |difference| < 5 grey levels on the central disc (radius 90 px).

    Bilinear resampling of a cloth texture with a 4-7 px period costs ~3 levels by itself.
    """
    w = SimWorld(
        RigConfig.model_validate(
            {"sim": {"scene": {"preset": "blouse_button", "seed": 0}, "nuisance": QUIET}}
        )
    )
    feat = next(f for f in w.surface.features if f.kind == "button")
    t = math.radians(yaw_deg)
    img0 = render_camera(w.surface, feat.x, feat.y, 0.0, w.round.camera, None)
    imgt = render_camera(w.surface, feat.x, feat.y, t, w.round.camera, None)

    def rotated(angle_deg: float) -> np.ndarray:
        m = cv2.getRotationMatrix2D((127.5, 127.5), angle_deg, 1.0)
        return cv2.warpAffine(img0, m, (256, 256), flags=cv2.INTER_LINEAR)

    rr, cc = np.mgrid[0:256, 0:256]
    disc = (rr - 127.5) ** 2 + (cc - 127.5) ** 2 < 90**2

    def err(img: np.ndarray) -> float:
        return float(np.abs(img.astype(np.float32) - imgt.astype(np.float32))[disc].mean())

    # content turns clockwise on screen for a positive (counter-clockwise) tool yaw
    assert err(rotated(-yaw_deg)) < 5.0
    assert err(rotated(yaw_deg)) > 2 * err(rotated(-yaw_deg))
