"""Augmentations: torchvision v2 semantics, CPU/GPU-path parity, seeds, rotation labels."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F  # noqa: N812
import torchvision.transforms.v2.functional as TF  # noqa: N812
from torch.utils.data import DataLoader, default_collate
from torchvision.transforms import InterpolationMode

from dataset.augment import (
    CONTACT_ZERO,
    AugmentConfig,
    _warp,
    adjust_brightness,
    adjust_contrast,
    adjust_hue,
    adjust_saturation,
    angle_of_blob,
    apply_batch,
    apply_numpy,
    blur,
    blur_kernel,
    contact_image,
    draw_params,
    pair_correspondence,
    prescale,
    rotation_label,
    self_view_params,
    self_view_size,
    stack_params,
    tactile_self_view,
    to_float_nchw,
    view,
    vision_self_view,
)
from dataset.manifest import Manifest
from dataset.reader import ShardReader
from dataset.torch_datasets import ContrastivePairs, RotationPairs, augment_on_device
from dataset.versions import DatasetStore
from schemas.training import MAX_VISION_OFFSET_MM


@pytest.fixture(scope="module")
def reader(collected: Path, version: Manifest) -> ShardReader:
    return DatasetStore(collected).reader(version)


def test_geometry_equals_torchvision_rotate_then_center_crop() -> None:
    config = AugmentConfig()
    gen = torch.Generator().manual_seed(0)
    camera = torch.randint(0, 256, (3, 256, 256), dtype=torch.uint8, generator=gen)
    cam, _ = to_float_nchw(camera, torch.zeros(3, 8, 8, 3, dtype=torch.uint8))
    angles = torch.tensor([17.0, 123.5, 301.0])
    out = _warp(
        cam,
        torch.full((3,), 0.125),
        angles,
        torch.zeros(3, 2),
        torch.zeros(3, dtype=torch.bool),
        config,
    )
    for i in range(3):
        ref = TF.center_crop(
            TF.rotate(cam[i], float(angles[i]), interpolation=InterpolationMode.BILINEAR),
            [128, 128],
        )
        assert (ref - out[i]).abs().max() < 1e-3


@pytest.mark.parametrize(
    ("ours", "theirs", "factors"),
    [
        (adjust_brightness, TF.adjust_brightness, [0.8, 1.0, 1.1]),
        (adjust_contrast, TF.adjust_contrast, [0.7, 1.0, 1.3]),
        (adjust_saturation, TF.adjust_saturation, [0.8, 1.0, 1.2]),
        (adjust_hue, TF.adjust_hue, [-0.05, 0.0, 0.05]),
    ],
)
def test_colour_ops_equal_torchvision_v2(
    ours: object, theirs: object, factors: list[float]
) -> None:
    x = torch.rand(3, 3, 40, 30, generator=torch.Generator().manual_seed(1))
    out = ours(x, torch.tensor(factors))  # type: ignore[operator]
    for i, f in enumerate(factors):
        assert (out[i] - theirs(x[i], f)).abs().max() < 1e-5  # type: ignore[operator]


@pytest.mark.parametrize(("contact_gain", "blur_share"), [(None, 0.0), (2.0, 0.0), (2.0, 0.7)])
def test_worker_path_and_device_path_give_the_same_pairs(
    reader: ShardReader, contact_gain: float | None, blur_share: float
) -> None:
    config = AugmentConfig(contact_gain=contact_gain, blur_share=blur_share)
    cpu = ContrastivePairs(reader, seed=3, config=config)
    device = ContrastivePairs(reader, seed=3, augment="device", config=config)
    positions = [0, 5, 11, 30]
    expected = default_collate([cpu[p] for p in positions])
    got = augment_on_device(default_collate([device[p] for p in positions]), cpu.config, "cpu")
    for key in ("vision", "tactile"):
        assert got[key].shape == expected[key].shape == (4, 3, 128, 128)
        diff = (got[key] - expected[key]).abs()
        assert float(diff.mean()) < 1.5 / 255 and float(diff.max()) < 12 / 255


def test_contact_image_is_the_signed_difference_about_mid_grey() -> None:
    background = np.full((4, 4, 3), 100, np.uint8)
    frame = background.copy()
    frame[0, 0] = (110, 90, 100)  # brighter in red, darker in green
    frame[1, 1] = (255, 0, 100)  # beyond what the gain can show: clipped, not wrapped
    contact = contact_image(frame, background, gain=2.0)
    assert contact.dtype == np.uint8
    assert contact[2, 2].tolist() == [CONTACT_ZERO] * 3
    assert contact[0, 0].tolist() == [148, 108, 128]
    assert contact[1, 1].tolist() == [255, 0, 128]


def test_a_contact_view_pads_with_no_contact_and_does_not_shift_it(
    reader: ShardReader,
) -> None:
    held = AugmentConfig(geometry=False, color=False, contact_gain=2.0)
    item = ContrastivePairs(reader, config=held)[0]["tactile"]
    # the 12 mm wide sensor in the 16 mm square: 16 columns of padding each side at 128 px
    assert torch.allclose(item[:, :, :12], torch.full_like(item[:, :, :12], CONTACT_ZERO / 255))
    raw = ContrastivePairs(reader, config=replace(held, contact_gain=None))[0]["tactile"]
    assert float(raw[:, :, :12].abs().max()) == 0.0  # a raw frame pads with black
    # the sensor's own pixels sit about mid grey (the contact is a small change), the raw frame
    # about the LED gradient's mean
    assert abs(float(item[:, :, 20:108].mean()) - CONTACT_ZERO / 255) < 0.05
    jittered = ContrastivePairs(reader, config=replace(held, color=True), seed=1)
    for position in range(8):
        pad = jittered[position]["tactile"][:, :, :12]
        assert float((pad - CONTACT_ZERO / 255).abs().max()) < 3 / 255  # contrast keeps 0


def test_same_seed_same_pairs_new_epoch_new_pairs(reader: ShardReader) -> None:
    a, b = ContrastivePairs(reader, seed=7), ContrastivePairs(reader, seed=7)
    assert torch.equal(a[4]["vision"], b[4]["vision"])
    assert torch.equal(a[4]["tactile"], b[4]["tactile"])
    b.set_epoch(1)
    assert not torch.equal(a[4]["vision"], b[4]["vision"])
    assert not torch.equal(a[4]["vision"], ContrastivePairs(reader, seed=8)[4]["vision"])


def test_dataloader_workers_open_their_own_files_and_agree(reader: ShardReader) -> None:
    data = RotationPairs(reader, seed=2)
    in_process = next(iter(DataLoader(data, batch_size=6, num_workers=0)))
    in_workers = next(iter(DataLoader(data, batch_size=6, num_workers=2)))
    assert torch.equal(in_process["vision"], in_workers["vision"])
    assert torch.equal(in_process["label"], in_workers["label"])


def test_no_border_in_the_camera_crop_at_any_angle() -> None:
    config = AugmentConfig()
    camera = np.full((256, 256), 200, np.uint8)
    tactile = np.full((320, 240, 3), 200, np.uint8)
    tactile, tactile_mm = prescale(tactile, 0.05, config)
    rng = np.random.default_rng(0)
    for _ in range(30):
        params = draw_params(rng, AugmentConfig(color=False), 0.125, tactile_mm)
        vision, touch = apply_numpy(camera, tactile, params, AugmentConfig(color=False))
        assert float(vision.min()) > 0.75  # no black fill reaches the crop
        assert float(touch.min()) == 0.0  # the tactile padding is the sensor's own edge


def _blob_pair() -> tuple[np.ndarray, np.ndarray]:
    """An aligned synthetic pair: one bright disc 4 mm right of and 2 mm above the centre."""
    cam = np.zeros((256, 256), np.uint8)
    tac = np.zeros((320, 240, 3), np.uint8)
    yy, xx = np.mgrid[0:256, 0:256]
    cam[((xx - 127.5) * 0.125 - 4) ** 2 + ((yy - 127.5) * 0.125 + 2) ** 2 < 1.5**2] = 255
    yy, xx = np.mgrid[0:320, 0:240]
    tac[((xx - 119.5) * 0.05 - 4) ** 2 + ((yy - 159.5) * 0.05 + 2) ** 2 < 1.5**2] = 255
    return cam, tac


def test_rotation_labels_match_the_applied_relative_rotation() -> None:
    # no shift: a 0.3 mm shift turns a blob 4.5 mm out by up to 4 degrees, noise for this check
    config = AugmentConfig(color=False, translate=0.0)
    cam, tac = _blob_pair()
    tac, tac_mm = prescale(tac, 0.05, config)
    rng = np.random.default_rng(11)
    width = config.bin_deg
    for _ in range(40):
        params = draw_params(rng, config, 0.125, tac_mm, rotation_pair=True)
        vision, touch = apply_numpy(cam, tac, params, config)
        measured = (angle_of_blob(touch) - angle_of_blob(vision)) % 360.0
        label = int(params["label"])
        # the label's bin centre is within half a bin (plus resampling error) of what was done
        error = (measured - label * width + 180.0) % 360.0 - 180.0
        assert abs(error) <= width / 2 + 2.0, (measured, label)
        truth = (measured - float(params["relative_deg"]) + 180.0) % 360.0 - 180.0
        assert abs(truth) < 2.0  # and the image turned by exactly the recorded angle
        assert label == int(rotation_label(float(params["relative_deg"]), 18))
    # a flip of both images keeps the relation (the flip comes before the rotations)
    assert math.isclose(float(rotation_label(9.99, 18)), 0) and rotation_label(10.01, 18) == 1


def test_contrastive_rotations_are_independent_per_modality() -> None:
    rng = np.random.default_rng(0)
    params = stack_params([draw_params(rng, AugmentConfig(), 0.125, 0.125) for _ in range(64)])
    assert not torch.allclose(params["v_angle"], params["t_angle"])
    assert bool((params["v_flip"] != params["t_flip"]).any())
    assert float(params["v_shift"].abs().max()) <= 0.02 * 16.0


def test_a_vision_offset_moves_only_contrastive_vision_views_within_its_disc() -> None:
    config = AugmentConfig(vision_offset_mm=4.0)
    rng = np.random.default_rng(3)
    pairs = stack_params([draw_params(rng, config, 0.125, 0.125) for _ in range(400)])
    radius = pairs["v_shift"].norm(dim=1)
    assert float(radius.max()) <= 4.0 and float(radius.max()) > 3.8  # out to the disc's rim
    assert float((radius < 2.0).float().mean()) == pytest.approx(0.25, abs=0.07)  # uniform area
    assert float(pairs["t_shift"].abs().max()) <= 0.02 * 16.0  # the tactile view stays put
    turns = stack_params(
        [draw_params(rng, config, 0.125, 0.125, rotation_pair=True) for _ in range(100)]
    )
    assert float(turns["v_shift"].abs().max()) <= 0.02 * 16.0  # rotation pairs never offset
    still = replace(config, geometry=False)
    assert float(draw_params(rng, still, 0.125, 0.125)["v_shift"].abs().max()) == 0.0


def test_the_largest_vision_offset_shows_no_border_and_a_larger_one_is_refused() -> None:
    config = AugmentConfig(color=False, vision_offset_mm=MAX_VISION_OFFSET_MM)
    camera = np.full((256, 256), 200, np.uint8)
    tactile, tactile_mm = prescale(np.full((320, 240, 3), 200, np.uint8), 0.05, config)
    rng = np.random.default_rng(1)
    for _ in range(60):
        params = draw_params(rng, config, 0.125, tactile_mm)
        vision, _ = apply_numpy(camera, tactile, params, config)
        assert float(vision.min()) > 0.75
    with pytest.raises(ValueError, match="vision_offset_mm"):
        AugmentConfig(vision_offset_mm=5.0)


def test_a_vision_offset_moves_the_camera_content_by_that_much() -> None:
    cam, tac = _blob_pair()
    config = AugmentConfig(color=False, translate=0.0, hflip_p=0.0, rotation_deg=0.0)
    tac, tac_mm = prescale(tac, 0.05, config)
    rng = np.random.default_rng(5)
    plain = draw_params(rng, config, 0.125, tac_mm)
    moved = draw_params(rng, replace(config, vision_offset_mm=3.0), 0.125, tac_mm)
    centroids = []
    for params in (plain, moved):
        vision, _ = apply_numpy(cam, tac, params, config)
        ys, xs = np.nonzero(vision[0].numpy() > 0.5)
        centroids.append(np.array([xs.mean(), ys.mean()]) * 16.0 / config.size)
    shift = np.asarray(moved["v_shift"]) - np.asarray(plain["v_shift"])
    assert np.linalg.norm(centroids[1] - centroids[0]) == pytest.approx(
        float(np.linalg.norm(shift)), abs=0.3
    )


def test_blur_equals_torchvision_gaussian_blur_and_leaves_sigma_zero_alone() -> None:
    x = torch.rand(3, 2, 40, 40, generator=torch.Generator().manual_seed(0))
    got = blur(x, torch.tensor([0.0, 1.3, 2.0]))
    assert torch.equal(got[0], x[0])
    for i, sigma in ((1, 1.3), (2, 2.0)):
        size = len(blur_kernel(sigma))
        want = TF.gaussian_blur(x[i], [size, size], [sigma, sigma])
        assert torch.allclose(got[i], want, atol=1e-5)
    assert float(got[2].std()) < float(got[1].std()) < float(x[1].std())


def test_blur_is_drawn_per_modality_for_contrastive_pairs_only() -> None:
    config = AugmentConfig(blur_share=0.5, blur_sigma_mm=(0.3, 0.9))
    rng = np.random.default_rng(4)
    pairs = stack_params([draw_params(rng, config, 0.125, 0.125) for _ in range(600)])
    for key in ("v_blur", "t_blur"):
        on = pairs[key] > 0
        assert float(on.float().mean()) == pytest.approx(0.5, abs=0.07)
        assert float(pairs[key][on].min()) >= 0.3 and float(pairs[key].max()) <= 0.9
    both = ((pairs["v_blur"] > 0) & (pairs["t_blur"] > 0)).float().mean()
    assert float(both) == pytest.approx(0.25, abs=0.06)  # independent of each other
    turns = stack_params(
        [draw_params(rng, config, 0.125, 0.125, rotation_pair=True) for _ in range(50)]
    )
    assert float(turns["v_blur"].abs().max()) == float(turns["t_blur"].abs().max()) == 0.0
    still = draw_params(rng, replace(config, geometry=False), 0.125, 0.125)
    assert float(still["v_blur"]) == float(still["t_blur"]) == 0.0
    with pytest.raises(ValueError, match="blur_share"):
        AugmentConfig(blur_share=1.5)


def test_blur_draws_every_other_parameter_as_without_it() -> None:
    plain, blurred = AugmentConfig(), AugmentConfig(blur_share=1.0)
    a = draw_params(np.random.default_rng(9), plain, 0.125, 0.125)
    b = draw_params(np.random.default_rng(9), blurred, 0.125, 0.125)
    for key in a:
        if key not in ("v_blur", "t_blur"):
            assert torch.equal(a[key], b[key]), key
    assert float(b["v_blur"]) > 0 and float(b["t_blur"]) > 0


def test_a_blurred_view_loses_the_weave_and_keeps_the_edge_on_both_paths() -> None:
    """A weave of 1.5 mm beside a step edge: sigma 1 mm wipes the weave, the step stays."""
    config = AugmentConfig(color=False, translate=0.0, hflip_p=0.0, rotation_deg=0.0)
    u = np.arange(256) * 0.125  # mm across the 32 mm camera patch
    weave = 60.0 * np.sin(2 * np.pi * u / 1.5)
    camera = np.clip(np.where(u < 16.0, 70.0, 180.0)[None, :] + weave[None, :], 0, 255)
    camera = np.repeat(camera, 256, axis=0).astype(np.uint8)
    tac, tac_mm = prescale(np.full((320, 240, 3), 100, np.uint8), 0.05, config)
    sharp = draw_params(np.random.default_rng(0), config, 0.125, tac_mm)
    soft = {**sharp, "v_blur": torch.tensor(1.0), "t_blur": torch.tensor(1.0)}
    rows = []
    for params in (sharp, soft):
        vision, touch = apply_numpy(camera, tac, params, config)
        rows.append(vision[0, 64].numpy())
        gpu_vision, gpu_touch = apply_batch(
            torch.from_numpy(camera)[None],
            torch.from_numpy(tac)[None],
            stack_params([params]),
            config,
        )
        assert torch.allclose(gpu_vision[0], vision, atol=2e-3)
        assert torch.allclose(gpu_touch[0], touch, atol=2e-3)
    sharp_row, soft_row = rows
    left, right = slice(8, 40), slice(88, 120)  # weave only, away from the step at 64
    assert sharp_row[left].std() > 0.15 and soft_row[left].std() < 0.01
    assert soft_row[right].mean() - soft_row[left].mean() > 0.35  # the edge is still there


def test_a_second_tactile_view_is_a_smaller_crop_of_the_same_contact() -> None:
    _, tac = _blob_pair()
    config = AugmentConfig(color=False)
    tac, tac_mm = prescale(tac, 0.05, config)
    rng = np.random.default_rng(2)
    draws = [self_view_params(rng, config, (0.5, 0.8)) for _ in range(300)]
    sides = np.array([float(d["field_mm"]) for d in draws]) / config.field_mm
    assert 0.5 <= sides.min() < 0.52 and 0.78 < sides.max() <= 0.8
    reach = np.array([float(d["shift"].abs().max()) for d in draws])
    assert bool((reach <= (1.0 - sides) * config.field_mm / 2.0 + 1e-6).all())  # inside the field
    assert len({round(float(d["angle"])) for d in draws}) > 100  # turned anew, any way
    # side 0.75 of the field, not turned, centred: the blob 4 mm right, 2 mm up, 4/3 as large
    still = self_view_params(rng, config, (0.75, 0.75))
    still.update(angle=torch.tensor(0.0), flip=torch.tensor(False), shift=torch.zeros(2))
    still.update(color=torch.tensor([1.0, 1.0, 1.0, 0.0]))
    crop = tactile_self_view(tac, tac_mm, still, config)[0].numpy()
    side = self_view_size(config)
    assert crop.shape == (side, side) and side == round(config.size * 2 / 3)
    whole = view(tac, tac_mm, config)[..., 0].astype(np.float32) / 255.0
    ys, xs = np.nonzero(crop > 0.5)
    px_per_mm = side / (0.75 * config.field_mm)
    centre = (side - 1) / 2.0
    assert xs.mean() - centre == pytest.approx(4.0 * px_per_mm, abs=1.0)
    assert centre - ys.mean() == pytest.approx(2.0 * px_per_mm, abs=1.0)
    scale = px_per_mm / (config.size / config.field_mm)  # 8/9: about the first view's
    assert len(xs) / int((whole > 0.5).sum()) == pytest.approx(scale**2, rel=0.1)


def test_a_second_vision_view_is_a_grayscale_crop_of_the_same_patch() -> None:
    cam, _ = _blob_pair()
    config = AugmentConfig(color=False, vision_channels=3)  # the contract's 1 channel anyway
    rng = np.random.default_rng(4)
    colours = np.array(
        [self_view_params(rng, config, (0.5, 0.8), "vision")["color"].numpy() for _ in range(200)]
    )
    # the camera's jitter (contrast 0.7-1.3, no hue), not the gel's (0.9-1.1, hue 0.05)
    assert colours[:, 1].min() < 0.8 and colours[:, 1].max() > 1.2 and not colours[:, 3].any()
    # side 0.75 of the field, not turned, centred: the disc 4 mm right, 2 mm up, as in the first
    still = self_view_params(rng, config, (0.75, 0.75), "vision")
    still.update(angle=torch.tensor(0.0), flip=torch.tensor(False), shift=torch.zeros(2))
    still.update(color=torch.tensor([1.0, 1.0, 1.0, 0.0]))
    crop = vision_self_view(cam, 0.125, still, config)
    side = self_view_size(config)
    assert crop.shape == (1, side, side) and crop.dtype == torch.float32
    ys, xs = np.nonzero(crop[0].numpy() > 0.5)
    px_per_mm = side / (0.75 * config.field_mm)
    centre = (side - 1) / 2.0
    assert xs.mean() - centre == pytest.approx(4.0 * px_per_mm, abs=1.0)
    assert centre - ys.mean() == pytest.approx(2.0 * px_per_mm, abs=1.0)
    # the disc of 1.5 mm radius, at the crop's scale
    assert len(xs) == pytest.approx(math.pi * (1.5 * px_per_mm) ** 2, rel=0.15)


def test_pairs_with_a_second_tactile_view_are_the_same_pairs(reader: ShardReader) -> None:
    plain = ContrastivePairs(reader, seed=3)
    doubled = ContrastivePairs(reader, seed=3, self_crop=(0.5, 0.8))
    a, b = plain[2], doubled[2]
    assert torch.equal(a["vision"], b["vision"]) and torch.equal(a["tactile"], b["tactile"])
    assert "tactile_2" not in a and b["tactile_2"].shape == (3, 85, 85)  # 2/3 of 128
    assert not torch.equal(b["tactile_2"], b["tactile"])
    again = ContrastivePairs(reader, seed=3, self_crop=(0.5, 0.8))[2]["tactile_2"]
    assert torch.equal(again, b["tactile_2"])  # seeded
    with pytest.raises(ValueError, match="augment='cpu'"):
        ContrastivePairs(reader, augment="device", self_crop=(0.5, 0.8))


def test_pairs_with_a_second_vision_view_are_the_same_pairs(reader: ShardReader) -> None:
    plain = ContrastivePairs(reader, seed=3, self_crop=(0.5, 0.8))
    both = ContrastivePairs(reader, seed=3, self_crop=(0.5, 0.8), vision_self_crop=(0.5, 0.8))
    a, b = plain[2], both[2]
    for key in ("vision", "tactile", "tactile_2"):
        assert torch.equal(a[key], b[key])  # the camera's view draws from its own generator
    assert "vision_2" not in a and b["vision_2"].shape == (1, 85, 85)
    again = ContrastivePairs(reader, seed=3, vision_self_crop=(0.5, 0.8))[2]
    assert torch.equal(again["vision_2"], b["vision_2"]) and "tactile_2" not in again
    with pytest.raises(ValueError, match="augment='cpu'"):
        ContrastivePairs(reader, augment="device", vision_self_crop=(0.5, 0.8))


def _plane(width: int, height: int, mm_per_px: float) -> np.ndarray:
    """A smooth pattern of the plane about the contact, at an image's pixel centres."""
    xs = (np.arange(width) - (width - 1) / 2) * mm_per_px
    ys = (np.arange(height) - (height - 1) / 2) * mm_per_px
    x, y = np.meshgrid(xs, ys)
    level = 0.5 + 0.2 * np.sin(1.3 * x + 0.4 * y) + 0.2 * np.cos(0.9 * y - 0.5 * x)
    return np.asarray(level * 255, dtype=np.uint8)


def test_pair_correspondence_finds_each_tactile_point_in_the_vision_view() -> None:
    # one pattern of the plane, seen by the camera (32 mm at 0.125 mm/px) and by the gel
    # (16 x 12 mm at 0.05 mm/px): sampled where the map says, the turned, flipped and shifted
    # vision view shows what the tactile view shows, wherever that point is on the gel
    config = AugmentConfig(size=96, color=False, vision_channels=1)
    camera, camera_mm = prescale(_plane(256, 256, 0.125), 0.125, config)
    gel = np.repeat(_plane(320, 240, 0.05)[..., None], 3, axis=2)
    tactile, tactile_mm = prescale(gel, 0.05, config)
    centres = (torch.arange(96) * 2 + 1) / 96 - 1
    y, x = torch.meshgrid(centres, centres, indexing="ij")
    points = torch.stack([x, y, torch.ones_like(x)], -1)
    found_errors, naive_errors = [], []
    for seed in range(8):
        params = draw_params(np.random.default_rng(seed), config, camera_mm, tactile_mm)
        vision, touch = apply_numpy(camera, tactile, params, config)
        height, width = tactile.shape[:2]
        geometry = pair_correspondence(params, config, width * tactile_mm, height * tactile_mm)
        assert geometry.shape == (2, 2, 3) and geometry.dtype == torch.float32
        on_gel, seen = points @ geometry[0].T, points @ geometry[1].T
        inside = (on_gel.abs() < 0.95).all(-1) & (seen.abs() < 0.95).all(-1)
        assert 0.3 < float(inside.float().mean()) < 1.0  # the gel's band less turned corners
        found = F.grid_sample(vision[None], seen[None], align_corners=False)[0, 0]
        naive = F.grid_sample(vision[None], points[None, ..., :2], align_corners=False)[0, 0]
        found_errors.append(float((found - touch[0]).abs()[inside].mean()))
        naive_errors.append(float((naive - touch[0]).abs()[inside].mean()))
        # off the gel the tactile view is its padding (black without a contact gain)
        padding = (on_gel.abs() > 1.05).any(-1)
        assert bool(padding.any()) and float(touch[0][padding].max()) < 0.01
    assert max(found_errors) < 0.01
    assert float(np.mean(naive_errors)) > 0.1  # the same points without the map: elsewhere


def test_pairs_with_their_correspondence_are_the_same_pairs(reader: ShardReader) -> None:
    plain, mapped = (
        ContrastivePairs(reader, seed=3)[2],
        ContrastivePairs(reader, seed=3, correspondence=True)[2],
    )
    assert torch.equal(plain["vision"], mapped["vision"])
    assert torch.equal(plain["tactile"], mapped["tactile"])
    assert "correspondence" not in plain and mapped["correspondence"].shape == (2, 2, 3)
    turn = mapped["correspondence"][1, :, :2]  # a turn and a flip, no scale
    assert torch.allclose(turn @ turn.T, torch.eye(2), atol=1e-5)
    with pytest.raises(ValueError, match="augment='cpu'"):
        ContrastivePairs(reader, augment="device", correspondence=True)
