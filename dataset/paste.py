"""Pasted pairs: new contrastive pairs that differ from one of the batch's by a local patch.

A pair's two views show the same physical square (:func:`dataset.augment.pair_correspondence`
says where each tactile point lies in the vision view), so a disc of another pair can be pasted
into both of its images at the same physical points: the result is a consistent pair of its own
(what the gel feels there is what the camera sees there), and the hard negative of the pair it
was made from, from which it differs by the disc alone. A global embedding that must tell the two
apart has to keep what a few millimetres of the contact show, as a knot on a thread or a nut
under foam does, instead of the surface around it that the rest of the batch already tells
apart.

Batched torch on the device, after the views are made (CPU or GPU alike): the tactile view takes
the donor's pixels at the same view coordinates; the vision view takes the donor's vision
pixels at the same physical points, one affine resample per pair (the two views' turns and
flips differ). The disc is kept to where both pairs' views show the gel and the camera patch.

What the disc carries is the donor's pixels (``"patch"``: its weave and thread come along, so the
pasted pair is told apart by a foreign surface), or with ``"relief"`` only the donor's relief,
the band between :data:`RELIEF_FINE_MM` and the disc's radius, added to the recipient's own
pixels: a knot's ring or a button's rim laid on the recipient's weave, which is what a knot on
its thread is and what a patch of another surface never shows.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F  # noqa: N812  (torch's conventional alias)

from dataset.augment import AugmentConfig, normalised_grid

FIELD_MM = AugmentConfig().field_mm  # both views' side
# discs are centred within this of the view's centre, less their radius: the 16 x 12 mm DIGIT
# gel's half-height, so that they lie on the gel at any turn (the rest is clipped)
GEL_HALF_HEIGHT_MM = 6.0
EDGE_MM = 0.5  # the disc's rim, a linear blend
# relief's fine scale (a Gaussian sigma): the sim's and the real fabrics' weave, knit and felt
# periods (0.5-1.5 mm) fall below it, so a relief carries a knot or a rim and not its cloth
RELIEF_FINE_MM = 0.5
# with strongest donors: each disc comes from this share of the batch whose salient discs show
# the most (a seam's crossing, a button, a knot), not from a plain weave with little to carry
STRONGEST_SHARE = 0.25


def _inverse(affine: torch.Tensor) -> torch.Tensor:
    """(K, 2, 3) ``[M | b]`` -> ``[M^-1 | -M^-1 b]``."""
    m_inv = torch.linalg.inv(affine[:, :, :2])
    return torch.cat([m_inv, -(m_inv @ affine[:, :, 2:])], -1)


def _apply(affine: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """(K, 2, 3) maps of (K, h, w, 3) homogeneous points -> (K, h, w, 2)."""
    return torch.einsum("khwj,kij->khwi", points, affine)


def _inside(points: torch.Tensor) -> torch.Tensor:
    return (points.abs() <= 1).all(-1)


def patch_weight(
    points: torch.Tensor,
    centres: torch.Tensor,
    radius: float,
    edge: float,
    recipient: torch.Tensor,
    donor: torch.Tensor,
) -> torch.Tensor:
    """How much of the donor each tactile-view point takes, in [0, 1]: (K, h, w).

    ``points``: (K, h, w, 3) homogeneous tactile-view coordinates; ``centres``: (K, 2); the disc
    of ``radius`` has a linear rim ``edge`` wide (both normalised: the view's half side is 1), so
    no hard step marks the paste. Zero wherever either pair's view misses the gel or the camera
    patch there (``recipient``, ``donor``: (K, 2, 2, 3) correspondences).
    """
    distance = (points[..., :2] - centres[:, None, None, :]).norm(dim=-1)
    disc = ((radius - distance) / edge + 0.5).clamp(0.0, 1.0)
    shown = torch.ones_like(disc, dtype=torch.bool)
    for geometry in (recipient, donor):
        shown &= _inside(_apply(geometry[:, 0], points)) & _inside(_apply(geometry[:, 1], points))
    weight: torch.Tensor = disc * shown
    return weight


def separable_blur(images: torch.Tensor, sigma_px: float) -> torch.Tensor:
    """A Gaussian blur of (N, C, H, W) ``images`` as two 1-D passes with reflected borders, as
    torchvision's ``gaussian_blur`` pads, at a cost linear in the kernel (its 2-D kernel costs
    the square: 73 x 73 taps for the 2 mm band at 96 px)."""
    half = min(max(round(3 * sigma_px), 1), min(images.shape[-2:]) - 1)
    taps = torch.arange(-half, half + 1, device=images.device, dtype=images.dtype)
    kernel = torch.exp(-0.5 * (taps / sigma_px) ** 2)
    kernel = kernel / kernel.sum()
    n, c, h, w = images.shape
    flat = images.reshape(n * c, 1, h, w)
    flat = F.conv2d(F.pad(flat, (half, half, 0, 0), mode="reflect"), kernel.view(1, 1, 1, -1))
    flat = F.conv2d(F.pad(flat, (0, 0, half, half), mode="reflect"), kernel.view(1, 1, -1, 1))
    return flat.reshape(n, c, h, w)


def relief(
    images: torch.Tensor, fine: float, coarse: float, shown: torch.Tensor | None = None
) -> torch.Tensor:
    """The band of (N, C, H, W) ``images`` between two Gaussian sigmas (normalised: the view's
    half side is 1): the blur at ``fine`` less the blur at ``coarse``, without the weave below
    ``fine`` or the shading and the overall press above ``coarse``. With ``shown`` (N, H, W),
    the blurs are of the shown pixels alone (normalised convolution), so that the padding
    beside a turned gel does not enter the band as a rim."""
    half_px = images.shape[-1] / 2
    float_images = images.float()
    if shown is None:
        band = separable_blur(float_images, fine * half_px) - separable_blur(
            float_images, coarse * half_px
        )
        return band.to(images.dtype)
    weight = shown.to(torch.float32).unsqueeze(1)
    masked = float_images * weight
    levels = []
    for sigma in (fine, coarse):
        cover = separable_blur(weight, sigma * half_px).clamp_min(1e-3)
        levels.append(separable_blur(masked, sigma * half_px) / cover)
    return ((levels[0] - levels[1]) * weight).to(images.dtype)


def gel_relief(
    tactile: torch.Tensor, correspondence: torch.Tensor, fine: float, coarse: float
) -> torch.Tensor:
    """:func:`relief` of (K, 3, S, S) tactile views over their gel alone, where each view shows
    it by its pair's (K, 2, 2, 3) geometry."""
    points = normalised_grid(tactile.shape[-2], tactile.shape[-1], tactile.device)
    geometry = correspondence.to(tactile.device, torch.float32)[:, 0]
    on_gel = _inside(_apply(geometry, points.expand(len(tactile), -1, -1, -1)))
    return relief(tactile, fine, coarse, on_gel)


def paste_pairs(
    vision: torch.Tensor,
    tactile: torch.Tensor,
    correspondence: torch.Tensor,
    recipients: torch.Tensor,
    donors: torch.Tensor,
    centres: torch.Tensor,
    radius: float,
    edge: float,
    *,
    reliefs: tuple[torch.Tensor, torch.Tensor] | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """New views: each recipient pair with a disc of its donor pasted into both images.

    ``vision`` (B, C, S, S), ``tactile`` (B, 3, S, S) and ``correspondence`` (B, 2, 2, 3) are a
    batch's views and geometry; ``recipients`` and ``donors`` (K,) index it; ``centres`` (K, 2)
    are the discs' centres in the tactile view's normalised coordinates. With ``reliefs``, the
    donors' vision and tactile reliefs (:func:`relief`, :func:`gel_relief`), the disc adds them
    to the recipient's pixels instead of replacing them. Returns the K new vision and tactile views
    (the recipients' correspondence is theirs too). The batch is not changed.
    """
    geometry = correspondence.to(tactile.device, torch.float32)
    into, come_from = geometry[recipients], geometry[donors]
    centres = centres.to(tactile.device, torch.float32)

    t_points = normalised_grid(tactile.shape[-2], tactile.shape[-1], tactile.device).expand(
        len(recipients), -1, -1, -1
    )
    t_weight = patch_weight(t_points, centres, radius, edge, into, come_from).unsqueeze(1)
    v_donor, t_donor = (vision[donors], tactile[donors]) if reliefs is None else reliefs
    new_tactile = _blend(tactile[recipients], t_donor, t_weight, reliefs is not None)

    # each recipient vision pixel -> its tactile-view point -> the donor's vision pixel there
    v_points = normalised_grid(vision.shape[-2], vision.shape[-1], vision.device).expand(
        len(recipients), -1, -1, -1
    )
    to_tactile = _inverse(into[:, 1])
    t_of_v = _apply(to_tactile, v_points)
    t_of_v_h = torch.cat([t_of_v, torch.ones_like(t_of_v[..., :1])], -1)
    v_weight = patch_weight(t_of_v_h, centres, radius, edge, into, come_from).unsqueeze(1)
    donor_at = _apply(come_from[:, 1], t_of_v_h)
    donor_vision = F.grid_sample(
        v_donor.float(), donor_at, mode="bilinear", align_corners=False
    ).to(vision.dtype)
    new_vision = _blend(vision[recipients], donor_vision, v_weight, reliefs is not None)
    return new_vision, new_tactile


def _blend(
    recipient: torch.Tensor, donor: torch.Tensor, weight: torch.Tensor, add: bool
) -> torch.Tensor:
    """The recipient with ``weight`` of the donor: in place of its own pixels, or added."""
    weight = weight.to(recipient.dtype)
    return recipient + weight * donor if add else torch.lerp(recipient, donor, weight)


def draw_pastes(
    batch: int,
    count: int,
    spread: float,
    device: torch.device,
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``count`` recipients (distinct), a donor for each (another pair of the batch) and disc
    centres uniform in a disc of ``spread`` about the tactile view's centre."""
    if batch < 2:
        raise ValueError(f"pasting needs a batch of 2 or more pairs, not {batch}")
    count = min(count, batch)
    recipients = torch.randperm(batch, generator=generator, device=device)[:count]
    step = torch.randint(1, batch, (count,), generator=generator, device=device)
    donors = (recipients + step) % batch
    angle = torch.rand(count, generator=generator, device=device) * (2 * torch.pi)
    reach = spread * torch.rand(count, generator=generator, device=device).sqrt()
    centres = torch.stack([reach * angle.cos(), reach * angle.sin()], -1)
    return recipients, donors, centres


def box_mean(images: torch.Tensor, side: int) -> torch.Tensor:
    """The mean over a ``side`` x ``side`` square about each pixel (odd ``side``), within the
    image: two 1-D passes, exact (the in-image count is the product of the two axes' counts)
    and ``side`` times cheaper than the square pool."""
    half = side // 2
    rows = F.avg_pool2d(images, (1, side), 1, (0, half), count_include_pad=False)
    return F.avg_pool2d(rows, (side, 1), 1, (half, 0), count_include_pad=False)


def salient_peaks(
    tactile: torch.Tensor, radius: float, spread: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Where each tactile view shows the most within a disc, and how much: (K, 2) normalised
    centres, within ``spread`` of the view's centre, of the disc of ``radius`` whose pixels
    deviate most from the view's blur at twice the disc's width (what a knot, a button or a
    seam's crossing presses into the gel, and not the LED gradient or the overall press), and
    (K,) that disc's mean squared deviation."""
    size = tactile.shape[-1]
    disc = max(round(radius * size), 1) | 1  # the disc's diameter in pixels, odd
    wide = min(2 * disc + 1, size - (1 - size % 2))
    gray = tactile.float().mean(1, keepdim=True)
    energy = (gray - box_mean(gray, wide)) ** 2
    for _ in range(2):  # twice: a peaked window, whose maximum is the blob's centre, not a plateau
        energy = box_mean(energy, disc)
    points = normalised_grid(size, size, tactile.device)[..., :2]
    energy = energy[:, 0].masked_fill(points.norm(dim=-1) > spread, -1.0)
    strength, best = energy.flatten(1).max(1)
    return points.flatten(0, 1)[best], strength


def strongest_donors(
    strength: torch.Tensor, recipients: torch.Tensor, generator: torch.Generator | None = None
) -> torch.Tensor:
    """A donor for each recipient, drawn from the :data:`STRONGEST_SHARE` of the batch whose
    ``strength`` (B,) is highest (at least two pairs), never the recipient itself."""
    ranked = strength.argsort(descending=True)[: max(2, round(STRONGEST_SHARE * len(strength)))]
    pick = torch.randint(
        0, len(ranked), recipients.shape, generator=generator, device=strength.device
    )
    donors = ranked[pick]
    clash = donors == recipients.to(donors.device)
    donors[clash] = ranked[(pick[clash] + 1) % len(ranked)]  # the next one: another pair
    return donors


class PastedBatch(NamedTuple):
    """A batch of ``n`` pairs with its pasted pairs appended: row ``n + k`` of the views is
    pair ``recipients[k]`` with a disc pasted in, and so that pair's hard negative."""

    vision: torch.Tensor
    tactile: torch.Tensor
    correspondence: torch.Tensor
    recipients: torch.Tensor  # (count,) int64


def with_pasted(
    vision: torch.Tensor,
    tactile: torch.Tensor,
    correspondence: torch.Tensor,
    share: float,
    radius_mm: float,
    *,
    salient: bool = False,
    relief_only: bool = False,
    strongest: bool = False,
    generator: torch.Generator | None = None,
) -> PastedBatch:
    """A batch (vision, tactile, correspondence) with ``share`` of its pairs pasted anew
    (:func:`paste_pairs`, random recipients and donors) and appended: the pasted pairs keep
    their recipients' geometry. The discs lie at random, or with ``salient`` where each donor's
    tactile view shows the most (:func:`salient_peaks`, of the relief alone with
    ``relief_only``); they carry the donor's pixels, or with ``relief_only`` its relief alone
    (from :data:`RELIEF_FINE_MM` to the radius) on the recipient's own. With ``strongest``
    (and ``salient``) the donors are drawn from the pairs whose salient discs show the most
    (:func:`strongest_donors`). A batch of one pair, or a share that rounds to none, comes back
    as it is, with no recipients."""
    if strongest and not salient:
        raise ValueError("strongest donors are chosen by their salient discs: set salient too")
    batch = len(vision)
    count = round(share * batch)
    if batch < 2 or count == 0:
        none = torch.zeros(0, dtype=torch.int64, device=vision.device)
        return PastedBatch(vision, tactile, correspondence, none)
    half = FIELD_MM / 2
    spread = max(GEL_HALF_HEIGHT_MM - radius_mm, 0.0) / half
    radius, fine = radius_mm / half, RELIEF_FINE_MM / half
    recipients, donors, centres = draw_pastes(batch, count, spread, vision.device, generator)
    # the views the discs come from: every pair's when the strongest are chosen, else the donors'
    sources = torch.arange(batch, device=donors.device) if strongest else donors
    shown = tactile[sources]
    if relief_only:  # pasted, and searched: the weave's fine deviations would hide a knot's ring
        shown = gel_relief(shown, correspondence[sources.to(correspondence.device)], fine, radius)
    if salient:
        found, strength = salient_peaks(shown, radius, spread)
        if strongest:
            donors = strongest_donors(strength, recipients, generator)
            found, shown = found[donors], shown[donors]
        centres = found
    reliefs = (relief(vision[donors], fine, radius), shown) if relief_only else None
    new_vision, new_tactile = paste_pairs(
        vision,
        tactile,
        correspondence,
        recipients,
        donors,
        centres,
        radius,
        EDGE_MM / half,
        reliefs=reliefs,
    )
    return PastedBatch(
        torch.cat([vision, new_vision]),
        torch.cat([tactile, new_tactile]),
        torch.cat([correspondence, correspondence[recipients.to(correspondence.device)]]),
        recipients,
    )
