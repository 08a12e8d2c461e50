"""Pasted pairs: a disc of one pair in both views of another, at the same physical points."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F  # noqa: N812

from dataset.augment import (
    AugmentConfig,
    apply_numpy,
    draw_params,
    normalised_grid,
    pair_correspondence,
    prescale,
)
from dataset.paste import (
    EDGE_MM,
    FIELD_MM,
    RELIEF_FINE_MM,
    box_mean,
    draw_pastes,
    gel_relief,
    paste_pairs,
    relief,
    salient_peaks,
    strongest_donors,
    with_pasted,
)

SIZE = 96


def _plane(width: int, height: int, mm_per_px: float, phase: float) -> np.ndarray:
    """A smooth pattern of the plane about the contact, at an image's pixel centres; another
    ``phase`` is another surface."""
    xs = (np.arange(width) - (width - 1) / 2) * mm_per_px
    ys = (np.arange(height) - (height - 1) / 2) * mm_per_px
    x, y = np.meshgrid(xs, ys)
    level = 0.5 + 0.2 * np.sin(1.3 * x + 0.4 * y + phase) + 0.2 * np.cos(0.9 * y - 0.5 * x - phase)
    return np.asarray(level * 255, dtype=np.uint8)


def _pairs(phases: list[float]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """One pair per surface, each drawn its own turn, flip and shift (no colour): vision
    (B, 1, S, S), tactile (B, 3, S, S) and their correspondence."""
    config = AugmentConfig(size=SIZE, color=False, vision_channels=1)
    visions, touches, geometries = [], [], []
    for seed, phase in enumerate(phases):
        camera, camera_mm = prescale(_plane(256, 256, 0.125, phase), 0.125, config)
        gel = np.repeat(_plane(320, 240, 0.05, phase)[..., None], 3, axis=2)
        tactile, tactile_mm = prescale(gel, 0.05, config)
        params = draw_params(np.random.default_rng(seed + 11), config, camera_mm, tactile_mm)
        vision, touch = apply_numpy(camera, tactile, params, config)
        height, width = tactile.shape[:2]
        geometries.append(
            pair_correspondence(params, config, width * tactile_mm, height * tactile_mm)
        )
        visions.append(vision)
        touches.append(touch)
    return torch.stack(visions), torch.stack(touches), torch.stack(geometries)


def _mm(value: float) -> float:
    return value / (FIELD_MM / 2)


def test_a_pasted_pair_shows_the_donor_in_both_views_at_the_same_points() -> None:
    vision, tactile, geometry = _pairs([0.0, 1.7, 3.1])
    recipients, donors = torch.tensor([0, 1, 2]), torch.tensor([1, 2, 0])
    centres = torch.tensor([[0.1, -0.2], [-0.3, 0.15], [0.0, 0.3]])
    radius, edge = _mm(2.5), _mm(EDGE_MM)
    new_vision, new_tactile = paste_pairs(
        vision, tactile, geometry, recipients, donors, centres, radius, edge
    )
    assert new_vision.shape == (3, 1, SIZE, SIZE) and new_tactile.shape == (3, 3, SIZE, SIZE)
    points = normalised_grid(SIZE, SIZE, torch.device("cpu"))
    for k in range(3):
        distance = (points[..., :2] - centres[k]).norm(dim=-1)
        inner, outer = distance < radius - edge, distance > radius + edge
        # the tactile view: the donor's pixels inside the disc, the recipient's outside
        assert torch.equal(new_tactile[k][:, inner], tactile[donors[k]][:, inner])
        assert torch.equal(new_tactile[k][:, outer], tactile[recipients[k]][:, outer])
        # the disc's area, at the view's scale (it lies on both gels here)
        px_per_mm = SIZE / FIELD_MM
        weight_one = int(inner.sum())
        assert weight_one == pytest.approx(math.pi * ((2.5 - EDGE_MM) * px_per_mm) ** 2, rel=0.1)
        # the vision view: at each tactile point's place, what the new tactile view shows there
        seen = points @ geometry[recipients[k], 1].T
        found = F.grid_sample(new_vision[k : k + 1], seen[None], align_corners=False)[0, 0]
        before = F.grid_sample(vision[k : k + 1], seen[None], align_corners=False)[0, 0]
        assert float((found - new_tactile[k, 0])[inner].abs().mean()) < 0.015
        shown = (points @ geometry[k, 0].T).abs().lt(0.95).all(-1) & seen.abs().lt(0.95).all(-1)
        assert float((found - new_tactile[k, 0])[outer & shown].abs().mean()) < 0.015
        assert float((before - new_tactile[k, 0])[inner].abs().mean()) > 0.05  # the donor's
        # the recipient's camera pixels far from the disc are untouched
        to_tactile = torch.linalg.inv(torch.cat([geometry[k, 1], torch.tensor([[0.0, 0.0, 1.0]])]))
        there = points @ to_tactile.T  # each vision pixel's tactile-view point
        untouched = (there[..., :2] - centres[k]).norm(dim=-1) > radius + edge
        assert torch.equal(new_vision[k][:, untouched], vision[k][:, untouched])
    assert torch.equal(vision, _pairs([0.0, 1.7, 3.1])[0])  # the batch is not changed


def test_the_disc_is_kept_to_where_both_pairs_show_the_gel_and_the_camera_patch() -> None:
    vision, tactile, geometry = _pairs([0.0, 1.7])
    points = normalised_grid(SIZE, SIZE, torch.device("cpu"))
    on_gel = torch.ones(SIZE, SIZE, dtype=torch.bool)
    for k in range(2):
        for view in range(2):
            on_gel &= (points @ geometry[k, view].T).abs().le(1).all(-1)
    # a disc over the whole view: wherever either pair misses the gel or the camera patch the
    # recipient keeps its own pixels (its padding, or the gel the camera does not show)
    centre = torch.tensor([[0.0, 0.0]])
    _, new_tactile = paste_pairs(
        vision, tactile, geometry, torch.tensor([0]), torch.tensor([1]), centre, 1.5, 0.01
    )
    off = ~on_gel
    assert bool(off.any()) and bool(on_gel.any())
    assert torch.equal(new_tactile[0][:, off], tactile[0][:, off])
    assert torch.equal(new_tactile[0][:, on_gel], tactile[1][:, on_gel])


def test_a_batch_with_pasted_pairs_keeps_its_own_and_appends_the_new() -> None:
    vision, tactile, geometry = _pairs([0.0, 1.7, 3.1, 4.4])
    gen = torch.Generator().manual_seed(0)
    v, t, g, recipients = with_pasted(vision, tactile, geometry, 0.5, 2.0, generator=gen)
    assert v.shape[0] == t.shape[0] == g.shape[0] == 6 and recipients.shape == (2,)
    assert (
        torch.equal(v[:4], vision) and torch.equal(t[:4], tactile) and torch.equal(g[:4], geometry)
    )
    # each new pair is one of the batch's with a disc changed: most of its tactile view is its own
    for k in range(4, 6):
        same = [(t[k] == tactile[i]).float().mean().item() for i in range(4)]
        source = int(np.argmax(same))
        assert 0.7 < same[source] < 1.0
        assert torch.equal(g[k], geometry[source])
        assert int(recipients[k - 4]) == source  # the batch names the pair it was made from
    alone = with_pasted(vision[:1], tactile[:1], geometry[:1], 0.5, 2.0)
    assert alone.vision.shape[0] == 1 and len(alone.recipients) == 0
    none = with_pasted(vision, tactile, geometry, 0.1, 2.0)  # rounds to no pair
    assert none.vision.shape[0] == 4 and len(none.recipients) == 0


def test_pastes_draw_distinct_recipients_other_donors_and_centres_in_reach() -> None:
    gen = torch.Generator().manual_seed(3)
    recipients, donors, centres = draw_pastes(8, 5, 0.4, torch.device("cpu"), gen)
    assert len(set(recipients.tolist())) == 5
    assert bool((recipients != donors).all()) and int(donors.max()) < 8
    assert float(centres.norm(dim=-1).max()) <= 0.4
    assert draw_pastes(3, 9, 0.4, torch.device("cpu"), gen)[0].shape == (3,)
    with pytest.raises(ValueError, match="2 or more"):
        draw_pastes(1, 1, 0.4, torch.device("cpu"))


def test_salient_discs_find_the_knot_not_the_gradient_or_the_press() -> None:
    # a contact image with a broad press and an LED-like gradient, and a 3 mm bright disc
    points = normalised_grid(SIZE, SIZE, torch.device("cpu"))
    x, y = points[..., 0], points[..., 1]
    where = torch.tensor([[0.3, -0.2], [-0.25, 0.1]])
    views = []
    for cx, cy in where.tolist():
        base = 0.5 + 0.15 * x + 0.1 * torch.exp(-(x**2 + y**2) / 0.5)
        knot = 0.2 * ((x - cx) ** 2 + (y - cy) ** 2 < _mm(1.5) ** 2).float()
        views.append((base + knot).expand(3, -1, -1))
    found = salient_peaks(torch.stack(views), _mm(2.0), _mm(4.0))[0]
    assert torch.allclose(found, where, atol=2.5 / SIZE)
    # beyond the reach the disc is never placed: the nearest point within it instead
    near = salient_peaks(torch.stack(views), _mm(2.0), 0.2)[0]
    assert float(near.norm(dim=-1).max()) <= 0.2


def test_salient_pastes_carry_the_donors_blob_into_the_recipient() -> None:
    vision, tactile, geometry = _pairs([0.0, 1.7])
    points = normalised_grid(SIZE, SIZE, torch.device("cpu"))
    blob = ((points[..., :2] - torch.tensor([0.2, 0.25])).norm(dim=-1) < _mm(1.2)).float()
    tactile = tactile.clone()
    tactile[1] = (tactile[1] + 0.4 * blob).clamp(0, 1)
    gen = torch.Generator().manual_seed(0)
    t = with_pasted(vision, tactile, geometry, 1.0, 2.0, salient=True, generator=gen).tactile
    # both pairs were pasted; the one made from pair 0 carries the core of pair 1's blob (the
    # disc's centre lies within a millimetre of it, on this strongly textured plane)
    core = (points[..., :2] - torch.tensor([0.2, 0.25])).norm(dim=-1) < _mm(0.6)
    made = [k for k in (2, 3) if bool((t[k][:, core] == tactile[1][:, core]).all())]
    assert len(made) == 1
    assert float((t[made[0]] - tactile[0]).abs().amax(0)[core].min()) > 0.1


def test_the_separable_box_mean_is_the_square_one() -> None:
    images = torch.rand(2, 1, 40, 40, generator=torch.Generator().manual_seed(0))
    square = F.avg_pool2d(images, 11, 1, 5, count_include_pad=False)
    assert torch.allclose(box_mean(images, 11), square, atol=1e-6)


def _weave(period_px: int = 4) -> torch.Tensor:
    """A fine checker (0.67 mm at 96 px): weave, which a relief leaves behind."""
    rows = torch.arange(SIZE)[:, None] // (period_px // 2)
    cols = torch.arange(SIZE)[None, :] // (period_px // 2)
    return ((rows + cols) % 2).float() - 0.5


def test_a_relief_paste_adds_the_donors_band_alone_to_the_recipients_own_pixels() -> None:
    vision, tactile, geometry = _pairs([0.0, 1.7, 3.1])
    tactile = tactile + 0.1 * _weave()  # every gel shows a fine weave on its smooth surface
    recipients, donors = torch.tensor([0, 1, 2]), torch.tensor([1, 2, 0])
    centres = torch.tensor([[0.1, -0.2], [-0.3, 0.15], [0.0, 0.3]])
    radius, edge, fine = _mm(2.5), _mm(EDGE_MM), _mm(RELIEF_FINE_MM)
    reliefs = (
        relief(vision[donors], fine, radius),
        gel_relief(tactile[donors], geometry[donors], fine, radius),
    )
    new_vision, new_tactile = paste_pairs(
        vision, tactile, geometry, recipients, donors, centres, radius, edge, reliefs=reliefs
    )
    points = normalised_grid(SIZE, SIZE, torch.device("cpu"))
    on_gel = (points @ geometry[donors, 0].transpose(1, 2)[:, None]).abs().le(1).all(-1)
    band = relief(tactile[donors], fine, radius, on_gel)
    assert torch.equal(band, reliefs[1])
    weave = _weave()
    for k in range(3):
        distance = (points[..., :2] - centres[k]).norm(dim=-1)
        inner, outer = distance < radius - edge, distance > radius + edge
        added = new_tactile[k] - tactile[recipients[k]]
        # inside the disc the recipient's own pixels (its weave too) plus the donor's band
        assert torch.allclose(added[:, inner], band[k][:, inner], atol=1e-5)
        assert torch.equal(new_tactile[k][:, outer], tactile[recipients[k]][:, outer])
        # the band is the donor's surface, not its weave: none of the checker comes along
        assert float(band[k][:, inner].abs().mean()) > 0.02
        carried = float((0.1 * weave * weave)[inner].mean())  # had the checker come along
        assert abs(float((added[0][inner] * weave[inner]).mean())) < 0.1 * carried
        # the camera view gains the same band at the same physical points
        seen = points @ geometry[recipients[k], 1].T
        gained = (new_vision - vision[recipients])[k : k + 1]
        gained = F.grid_sample(gained, seen[None], align_corners=False)[0, 0]
        assert float((gained - added[0])[inner].abs().mean()) < 0.2 * float(
            added[0][inner].abs().mean()
        )


def test_the_relief_of_a_view_keeps_a_knot_and_drops_the_weave_and_the_gradient() -> None:
    points = normalised_grid(SIZE, SIZE, torch.device("cpu"))
    x, y = points[..., 0], points[..., 1]
    knot = ((x - 0.3) ** 2 + (y + 0.2) ** 2 < _mm(1.5) ** 2).float()
    view = (0.5 + 0.3 * x + 0.1 * knot + 0.1 * _weave()).expand(1, 3, -1, -1)
    band = relief(view, _mm(RELIEF_FINE_MM), _mm(2.0))[0, 0]
    assert float(band[knot > 0].mean()) > 0.03  # the knot stands out
    assert abs(float((band * _weave()).mean())) < 0.1 * 0.1 * 0.25  # the weave is gone
    far = (points[..., :2] - torch.tensor([0.3, -0.2])).norm(dim=-1) > _mm(6.0)
    inside = points[..., :2].abs().amax(-1) < 0.6  # away from the view's border
    assert float(band[far & inside].abs().max()) < 0.005  # so is the gradient
    # where the salient disc of a relief lies: on the knot, not on a patch of coarser weave
    # that the raw view's deviations favour
    coarse = 0.25 * _weave(8) * ((x + 0.3) ** 2 + (y - 0.2) ** 2 < _mm(2.5) ** 2).float()
    busy = view + coarse
    raw = salient_peaks(busy, _mm(2.0), _mm(4.0))[0]
    found = salient_peaks(relief(busy, _mm(RELIEF_FINE_MM), _mm(2.0)), _mm(2.0), _mm(4.0))[0]
    assert torch.allclose(found, torch.tensor([[0.3, -0.2]]), atol=3 / SIZE)
    assert float((raw - torch.tensor([0.3, -0.2])).norm()) > _mm(2.0)


def test_the_separable_blur_is_torchvisions_gaussian_blur() -> None:
    from torchvision.transforms.v2.functional import gaussian_blur

    from dataset.paste import separable_blur

    images = torch.rand(2, 3, 40, 40, generator=torch.Generator().manual_seed(0))
    expected = gaussian_blur(images, [19, 19], [3.0, 3.0])
    assert torch.allclose(separable_blur(images, 3.0), expected, atol=1e-5)


def test_strongest_donors_come_from_the_top_quarter_and_are_never_the_recipient() -> None:
    gen = torch.Generator().manual_seed(0)
    strength = torch.rand(16, generator=gen)
    top = set(strength.argsort(descending=True)[:4].tolist())
    recipients = torch.randperm(16, generator=gen)[:8]
    for seed in range(20):
        donors = strongest_donors(strength, recipients, torch.Generator().manual_seed(seed))
        assert set(donors.tolist()) <= top
        assert bool((donors != recipients).all())
    # the strongest pair as every recipient: its donors are the others of the top
    donors = strongest_donors(strength, strength.argmax().repeat(50), gen)
    assert set(donors.tolist()) == top - {int(strength.argmax())}


def test_strongest_pastes_carry_the_batchs_blob_in_relief() -> None:
    vision, tactile, geometry = _pairs([0.0, 1.7, 3.1, 4.4, 5.0, 0.8, 2.3, 3.9])
    points = normalised_grid(SIZE, SIZE, torch.device("cpu"))
    where = torch.tensor([0.2, 0.25])
    blob = ((points[..., :2] - where).norm(dim=-1) < _mm(1.2)).float()
    tactile = tactile.clone()
    tactile[5] = (tactile[5] + 0.4 * blob).clamp(0, 1)  # one pair of eight holds a knot-like blob
    _, strength = salient_peaks(tactile, _mm(2.0), _mm(4.0))
    assert int(strength.argmax()) == 5
    gen = torch.Generator().manual_seed(0)
    t = with_pasted(
        vision,
        tactile,
        geometry,
        0.5,
        2.0,
        salient=True,
        relief_only=True,
        strongest=True,
        generator=gen,
    ).tactile
    # each pasted pair's donor is one of the two strongest, and the blob's pair gives its blob's
    # relief at the blob's place (the change against the nearest of the batch's own views)
    core = (points[..., :2] - where).norm(dim=-1) < _mm(0.6)
    gained = [float((t[k] - tactile).abs().amax(1)[:, core].mean(-1).min()) for k in range(8, 12)]
    assert max(gained) > 0.05
    with pytest.raises(ValueError, match="set salient too"):
        with_pasted(vision, tactile, geometry, 0.5, 2.0, strongest=True)
