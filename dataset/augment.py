"""The paper's augmentations (appendix), batched with per-sample parameters, on CPU or GPU.

What a pair becomes (both 128 x 128, 0.125 mm/px, a 16 mm x 16 mm view):

- Vision: the camera image (256 x 256 mono8, 32 mm: twice the tactile long side) is rotated about
  its centre, shifted and flipped, and the central 16 mm square is cut out. The crop's corners
  lie 11.3 mm (+ 0.45 mm of shift, or at most ``MAX_VISION_OFFSET_MM`` of a vision offset) from
  the centre, inside the 16 mm half-width, so no border ever shows, at any angle. Grayscale,
  replicated to 3 channels, no mean/std normalisation (the original code's choices).
- Tactile: the 16 mm x 12 mm DIGIT image (320 x 240 rgb8) is padded with black to the same 16 mm
  square (the original code padded to square too), rotated, shifted, flipped and resized: the
  padding is the only border, and it is the sensor's own edge. With ``contact_gain`` set, the
  image is first the *contact image* (:func:`contact_image`): the frame minus its round's
  no-contact frame, times the gain, about mid grey, so the encoder sees what the gel shows of
  the contact instead of the LED gradient that dominates a raw frame (PyTouch and TVL's
  ``--subtract_background`` do the same); its padding is mid grey (no contact), and its jitter
  scales the deviations (contrast) instead of shifting them (brightness).

A square crop is the choice: it is what the encoders take, and both modalities then cover the
same physical square at the same scale, so a rotation of one is a rotation of the other.

Both images are first downscaled to the output scale (0.125 mm/px) with area averaging, in the
worker, so no later bilinear sample aliases (and a GPU gets a sixth of the tactile bytes). The
geometry is then one affine warp per image that rotates, shifts, flips and crops (camera) or pads
(tactile) at once. Colour jitter follows ``torchvision.transforms.v2.ColorJitter``: brightness,
contrast, saturation and hue with the appendix's ranges, in a random order per sample, after the
geometry (on 128 x 128 instead of the full frame: the same operations on fewer pixels).

Two implementations of the same operations: :func:`apply_numpy` (OpenCV, one sample, in the
DataLoader workers: OpenCV's uint8 warp and HSV conversion are several times cheaper per core
than torch's small-tensor ops) and :func:`apply_batch` (torch, batched with per-sample
parameters, on the GPU). ``torchvision``'s v2 transforms draw one parameter set per call, i.e.
per batch, while the paper's augmentations are per sample, so the operations are re-implemented;
tests/dataset/test_augment.py checks the torch ones against ``torchvision.transforms.v2.functional``
and the OpenCV path against the torch path.

Parameters are drawn per sample from ``numpy.random.default_rng([seed, epoch, index])``, in the
DataLoader worker; the images are augmented there (CPU) or, batched, on the GPU with
:func:`apply_batch`: the same parameters give the same pairs on either path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
import numpy.typing as npt
import torch
import torch.nn.functional as F  # noqa: N812  (torch's conventional alias)

from schemas.training import MAX_BLUR_SIGMA_MM, MAX_VISION_OFFSET_MM

Params = dict[str, torch.Tensor]
U8 = npt.NDArray[np.uint8]
F32 = npt.NDArray[np.float32]


@dataclass(frozen=True)
class Jitter:
    """``ColorJitter`` ranges: factors drawn uniformly from each (hue: a shift in turns)."""

    brightness: tuple[float, float]
    contrast: tuple[float, float]
    saturation: tuple[float, float]
    hue: tuple[float, float]


# The paper's appendix: ColorJitter(brightness=(0.9, 1.1), contrast=(0.9, 1.1), saturation=0.2,
# hue=0.05) for tactile; brightness=(0.8, 1.1), contrast=(0.7, 1.3), saturation=0.2 for vision
# (saturation does nothing to a grayscale image, and hue is not jittered).
TACTILE_JITTER = Jitter((0.9, 1.1), (0.9, 1.1), (0.8, 1.2), (-0.05, 0.05))
VISION_JITTER = Jitter((0.8, 1.1), (0.7, 1.3), (0.8, 1.2), (0.0, 0.0))
# a contact image's zero is mid grey: brightness would shift it, contrast scales about it
CONTACT_JITTER = Jitter((1.0, 1.0), (0.9, 1.1), (0.8, 1.2), (-0.05, 0.05))
CONTACT_ZERO = 128  # the level of "no difference from the no-contact frame"


@dataclass(frozen=True)
class AugmentConfig:
    size: int = 128  # output side, pixels
    field_mm: float = 16.0  # output side, millimetres (the tactile long side)
    rotation_deg: float = 360.0  # angles drawn uniformly from [0, rotation_deg)
    translate: float = 0.02  # shift up to this fraction of the output side, per axis
    # contrastive pairs only: the vision view's centre drawn uniformly from a disc of this radius
    # (mm) about the contact centre instead of the small shift; None: the shift alone
    vision_offset_mm: float | None = None
    hflip_p: float = 0.5
    # contrastive pairs only: each modality's view is blurred (Gaussian, sigma drawn uniformly
    # from blur_sigma_mm) with this probability, independently of the other's, so a pair whose
    # one view lost the weave can only be matched by its shape (an edge, a corner, a seam)
    blur_share: float = 0.0
    blur_sigma_mm: tuple[float, float] = (0.25, 1.0)
    vision_jitter: Jitter = field(default=VISION_JITTER)
    tactile_jitter: Jitter = field(default=TACTILE_JITTER)
    rotation_bins: int = 18  # N_b of the rotation network
    vision_channels: int = 3  # grayscale replicated, as the ImageNet backbones expect
    geometry: bool = True  # False: no rotation, shift or flip (evaluation)
    color: bool = True  # False: no colour jitter (evaluation)
    contact_gain: float | None = None  # set: the tactile input is the contact image

    def __post_init__(self) -> None:
        offset = self.vision_offset_mm
        if offset is not None and not 0.0 <= offset <= MAX_VISION_OFFSET_MM:
            raise ValueError(
                f"vision_offset_mm must lie in [0, {MAX_VISION_OFFSET_MM}] (a larger offset "
                f"shows the camera patch's border), not {offset}"
            )
        low, high = self.blur_sigma_mm
        if not 0.0 <= self.blur_share <= 1.0 or not 0.0 < low <= high <= MAX_BLUR_SIGMA_MM:
            raise ValueError(
                f"blur_share must lie in [0, 1] and blur_sigma_mm be (low, high) with 0 < low <= "
                f"high <= {MAX_BLUR_SIGMA_MM}, not {self.blur_share} and {self.blur_sigma_mm}"
            )

    @property
    def px_per_mm(self) -> float:
        """The output views' scale."""
        return self.size / self.field_mm

    @property
    def bin_deg(self) -> float:
        return 360.0 / self.rotation_bins

    @property
    def tactile_border(self) -> int:
        """What the padding around the sensor reads: black, or no contact."""
        return CONTACT_ZERO if self.contact_gain is not None else 0

    def tactile_jitter_ranges(self) -> Jitter:
        return CONTACT_JITTER if self.contact_gain is not None else self.tactile_jitter


def contact_image(frame: U8, background: npt.ArrayLike, gain: float) -> U8:
    """``128 + gain * (frame - background)``, clipped to uint8, per channel: the contact alone.

    The arithmetic is signed (a DIGIT frame can be darker than its background where the gel is
    pressed), the result RGB like the frame. A gain of 2 keeps 99 % of what features change
    unclipped on the sim and leaves the cloth texture (a few levels) well above quantisation.
    """
    frame_f = np.asarray(frame, np.float32)
    diff = frame_f - np.asarray(background, np.float32)
    out = np.clip(np.float32(CONTACT_ZERO + 0.5) + np.float32(gain) * diff, 0, 255)
    result: U8 = out.astype(np.uint8)
    return result


def rotation_label(relative_deg: float | np.ndarray, bins: int) -> np.ndarray:
    """The bin of a relative rotation; bin k is centred on k * 360/bins (bin 0: no rotation)."""
    width = 360.0 / bins
    return np.floor(np.asarray(relative_deg) / width + 0.5).astype(np.int64) % bins


def _jitter_factors(rng: np.random.Generator, jitter: Jitter) -> np.ndarray:
    return np.array(
        [
            rng.uniform(*jitter.brightness),
            rng.uniform(*jitter.contrast),
            rng.uniform(*jitter.saturation),
            rng.uniform(*jitter.hue) if jitter.hue != (0.0, 0.0) else 0.0,
        ],
        dtype=np.float32,
    )


def offset_in_disc(rng: np.random.Generator, radius_mm: float) -> npt.NDArray[np.float64]:
    """A point drawn uniformly from the disc of ``radius_mm`` about the origin (x, y, mm)."""
    r = radius_mm * math.sqrt(rng.random())
    a = rng.uniform(0.0, 2.0 * math.pi)
    return np.array([r * math.cos(a), r * math.sin(a)])


def _blur_sigma(rng: np.random.Generator, config: AugmentConfig) -> float:
    """One view's blur sigma in mm: 0 (sharp) or, with ``blur_share``, from ``blur_sigma_mm``."""
    sigma = float(rng.uniform(*config.blur_sigma_mm))
    return sigma if rng.random() < config.blur_share else 0.0


def draw_params(
    rng: np.random.Generator,
    config: AugmentConfig,
    camera_mm_per_px: float,
    tactile_mm_per_px: float,
    rotation_pair: bool = False,
) -> Params:
    """One sample's parameters.

    Contrastive pairs: rotation, shift and flip independent per modality (appendix); with
    ``vision_offset_mm`` the vision view is moved off the contact centre (so a pair cannot be
    matched by where in the view a feature lies, only by what it is). Rotation pairs: one
    rotation and flip for both, then a relative rotation of the tactile image only, whose bin
    is the label.
    """
    shift = config.translate * config.field_mm
    geometry = config.geometry
    v_angle = rng.uniform(0.0, config.rotation_deg) if geometry else 0.0
    v_flip = bool(rng.random() < config.hflip_p) if geometry else False
    relative = 0.0
    if rotation_pair:
        t_flip = v_flip
        relative = rng.uniform(0.0, 360.0)
        t_angle = v_angle + relative
    else:
        t_angle = rng.uniform(0.0, config.rotation_deg) if geometry else 0.0
        t_flip = bool(rng.random() < config.hflip_p) if geometry else False
    v_shift = rng.uniform(-shift, shift, 2) if geometry else np.zeros(2)
    t_shift = rng.uniform(-shift, shift, 2) if geometry else np.zeros(2)
    if geometry and not rotation_pair and config.vision_offset_mm is not None:
        v_shift = offset_in_disc(rng, config.vision_offset_mm)
    ones = np.array([1.0, 1.0, 1.0, 0.0], np.float32)
    v_color = _jitter_factors(rng, config.vision_jitter) if config.color else ones
    t_color = _jitter_factors(rng, config.tactile_jitter_ranges()) if config.color else ones
    v_order, t_order = rng.permutation(4), rng.permutation(4)
    # drawn last and only when on, so a run without blur draws every other parameter as before
    blurred = geometry and not rotation_pair and config.blur_share > 0.0
    v_blur, t_blur = (_blur_sigma(rng, config), _blur_sigma(rng, config)) if blurred else (0.0, 0.0)
    return {
        "v_angle": torch.tensor(v_angle, dtype=torch.float32),
        "t_angle": torch.tensor(t_angle % 360.0, dtype=torch.float32),
        "v_shift": torch.from_numpy(v_shift.astype(np.float32)),
        "t_shift": torch.from_numpy(t_shift.astype(np.float32)),
        "v_flip": torch.tensor(v_flip),
        "t_flip": torch.tensor(t_flip),
        "v_color": torch.from_numpy(v_color),
        "t_color": torch.from_numpy(t_color),
        "v_order": torch.from_numpy(v_order),
        "t_order": torch.from_numpy(t_order),
        "v_blur": torch.tensor(v_blur, dtype=torch.float32),
        "t_blur": torch.tensor(t_blur, dtype=torch.float32),
        "relative_deg": torch.tensor(relative, dtype=torch.float32),
        "label": torch.tensor(
            int(rotation_label(relative, config.rotation_bins)) if rotation_pair else -1
        ),
        "camera_mm_per_px": torch.tensor(camera_mm_per_px, dtype=torch.float32),
        "tactile_mm_per_px": torch.tensor(tactile_mm_per_px, dtype=torch.float32),
    }


def self_view_params(
    rng: np.random.Generator,
    config: AugmentConfig,
    crop: tuple[float, float],
    modality: str = "tactile",
) -> Params:
    """A second view's parameters (the within-modality term of ``modality``): its own rotation,
    flip and colour jitter (that modality's), and a square crop whose side is a fraction drawn
    from ``crop`` of the field, centred anywhere that keeps it inside the field (before the
    turn)."""
    jitter = config.vision_jitter if modality == "vision" else config.tactile_jitter_ranges()
    side = rng.uniform(*crop)
    reach = (1.0 - side) * config.field_mm / 2.0
    return {
        "angle": torch.tensor(rng.uniform(0.0, config.rotation_deg), dtype=torch.float32),
        "flip": torch.tensor(bool(rng.random() < config.hflip_p)),
        "shift": torch.from_numpy(rng.uniform(-reach, reach, 2).astype(np.float32)),
        "field_mm": torch.tensor(side * config.field_mm, dtype=torch.float32),
        "color": torch.from_numpy(_jitter_factors(rng, jitter)),
        "order": torch.from_numpy(rng.permutation(4)),
    }


# --- prescale (in the worker, OpenCV) -------------------------------------------------------


def prescale(image: U8, mm_per_px: float, config: AugmentConfig) -> tuple[U8, float]:
    """Area-downscale to about the output scale; returns the image and its new mm/px.

    Images already at (or finer than 1.25x) the output scale are returned as they are: the
    camera at 0.125 mm/px needs nothing, the tactile image at 0.05 mm/px goes 320x240 -> 128x96.
    """
    ratio = (config.field_mm / config.size) / mm_per_px
    if ratio <= 1.25:
        return image, mm_per_px
    height, width = image.shape[:2]
    new_w, new_h = max(1, round(width / ratio)), max(1, round(height / ratio))
    out = cv2.resize(image, (new_w, new_h), interpolation=cv2.INTER_AREA)
    return np.asarray(out, dtype=np.uint8), mm_per_px * width / new_w


# --- geometry ---------------------------------------------------------------------------------


def _theta(
    angle_deg: torch.Tensor,
    shift_mm: torch.Tensor,
    flip: torch.Tensor,
    field_mm: float,
    in_w_mm: torch.Tensor,
    in_h_mm: torch.Tensor,
) -> torch.Tensor:
    """``affine_grid`` matrices (B, 2, 3): output coordinates -> input coordinates.

    Forward (input -> output, millimetres about the image centre, y down): flip x, rotate by the
    angle counter-clockwise as seen on screen (torchvision's convention), shift. The inverse
    maps each output pixel back into the input.
    """
    a = torch.deg2rad(angle_deg)
    c, s = torch.cos(a), torch.sin(a)
    f = torch.where(flip, -1.0, 1.0).to(c.dtype)
    half = field_mm / 2.0
    # inverse rotation R^T of [[c, s], [-s, c]] is [[c, -s], [s, c]]; flip multiplies row 0
    m00, m01 = f * c, -f * s
    m10, m11 = s, c
    sx, sy = 2.0 / in_w_mm, 2.0 / in_h_mm
    tx, ty = shift_mm[:, 0], shift_mm[:, 1]
    theta = torch.stack(
        [
            torch.stack([sx * m00 * half, sx * m01 * half, -sx * (m00 * tx + m01 * ty)], -1),
            torch.stack([sy * m10 * half, sy * m11 * half, -sy * (m10 * tx + m11 * ty)], -1),
        ],
        1,
    )
    return theta


def _warp(
    image: torch.Tensor,
    mm_per_px: torch.Tensor,
    angle: torch.Tensor,
    shift: torch.Tensor,
    flip: torch.Tensor,
    config: AugmentConfig,
    border: float = 0.0,
) -> torch.Tensor:
    """(B, C, H, W) float -> (B, C, size, size), sampled from the rotated, shifted view.

    The input should be prescaled (:func:`prescale`); an unscaled one is downscaled here with
    antialiasing, which is close to, but not the same as, the workers' area averaging."""
    out_mm_per_px = config.field_mm / config.size
    height, width = image.shape[-2:]
    ratio = out_mm_per_px / float(mm_per_px[0])
    if ratio > 1.25:  # downscale first so the bilinear sample does not alias
        image = F.interpolate(
            image,
            size=(round(height / ratio), round(width / ratio)),
            mode="bilinear",
            antialias=True,
            align_corners=False,
        )
    theta = _theta(angle, shift, flip, config.field_mm, width * mm_per_px, height * mm_per_px).to(
        image.dtype
    )
    grid = F.affine_grid(theta, [image.shape[0], 1, config.size, config.size], align_corners=False)
    # grid_sample pads with zeros: shift the image so that the border value is its zero
    out = F.grid_sample(
        image - border, grid, mode="bilinear", padding_mode="zeros", align_corners=False
    )
    return out + border


def turn_views(
    views: torch.Tensor, angles_deg: torch.Tensor, config: AugmentConfig
) -> torch.Tensor:
    """Views (B, C, S, S) turned about their centres by ``angles_deg`` (B,), counter-clockwise on
    screen as every rotation here: ``turn_views(view at a, b) == view at a + b`` inside the
    inscribed disc. What falls outside the square reads 0."""
    batch = views.shape[0]
    field = torch.full((batch,), config.field_mm, dtype=views.dtype, device=views.device)
    theta = _theta(
        angles_deg.to(views.dtype),
        torch.zeros(batch, 2, dtype=views.dtype, device=views.device),
        torch.zeros(batch, dtype=torch.bool, device=views.device),
        config.field_mm,
        field,
        field,
    )
    grid = F.affine_grid(theta, list(views.shape), align_corners=False)
    return F.grid_sample(views, grid, mode="bilinear", padding_mode="zeros", align_corners=False)


# --- blur -------------------------------------------------------------------------------------


def blur_kernel(sigma_px: float) -> F32:
    """A normalised 1-D Gaussian of radius ceil(3 sigma); sigma 0: the identity [1]."""
    if sigma_px <= 0.0:
        return np.ones(1, np.float32)
    radius = math.ceil(3.0 * sigma_px)
    x = np.arange(-radius, radius + 1, dtype=np.float64)
    k = np.exp(-0.5 * (x / sigma_px) ** 2)
    return np.asarray(k / k.sum(), dtype=np.float32)


def blur(x: torch.Tensor, sigma_px: torch.Tensor) -> torch.Tensor:
    """Gaussian blur of (B, C, H, W) with one sigma per sample (pixels; 0: untouched), as two
    1-D passes with reflected borders: the kernels of :func:`blur_kernel`, zero-padded to the
    batch's widest, so each sample gets exactly the kernel the OpenCV path uses."""
    sigmas = [float(s) for s in sigma_px.cpu()]
    if not any(s > 0.0 for s in sigmas):
        return x
    kernels = [blur_kernel(s) for s in sigmas]
    radius = max(len(k) for k in kernels) // 2
    taps = np.zeros((len(kernels), 2 * radius + 1), np.float32)
    for i, k in enumerate(kernels):
        r = len(k) // 2
        taps[i, radius - r : radius + r + 1] = k
    b, c, h, w = x.shape
    weight = torch.from_numpy(taps).to(x.device).repeat_interleave(c, dim=0)  # (B C, K)
    flat = x.reshape(1, b * c, h, w)
    flat = F.pad(flat, (radius, radius, 0, 0), mode="reflect")
    flat = F.conv2d(flat, weight[:, None, None, :], groups=b * c)
    flat = F.pad(flat, (0, 0, radius, radius), mode="reflect")
    flat = F.conv2d(flat, weight[:, None, :, None], groups=b * c)
    return flat.reshape(b, c, h, w)


def _blur_numpy(x: F32, sigma_px: float) -> F32:
    """:func:`blur` of one (H, W) or (H, W, C) image, by OpenCV."""
    if sigma_px <= 0.0:
        return x
    k = blur_kernel(sigma_px)
    out = cv2.sepFilter2D(x, cv2.CV_32F, k, k, borderType=cv2.BORDER_REFLECT_101)
    return np.asarray(out, dtype=np.float32).reshape(x.shape)


# --- colour -----------------------------------------------------------------------------------

_GRAY = (0.2989, 0.587, 0.114)  # torchvision's rgb_to_grayscale weights


def _gray(x: torch.Tensor) -> torch.Tensor:
    if x.shape[1] == 1:
        return x
    r, g, b = x.unbind(1)
    return (_GRAY[0] * r + _GRAY[1] * g + _GRAY[2] * b).unsqueeze(1)


def _per(x: torch.Tensor, factor: torch.Tensor) -> torch.Tensor:
    return factor.to(x.dtype).view(-1, 1, 1, 1)


def adjust_brightness(x: torch.Tensor, factor: torch.Tensor) -> torch.Tensor:
    return (x * _per(x, factor)).clamp_(0.0, 1.0)


def adjust_contrast(x: torch.Tensor, factor: torch.Tensor) -> torch.Tensor:
    mean = _gray(x).mean(dim=(1, 2, 3), keepdim=True)
    k = _per(x, factor)
    return (k * x + (1.0 - k) * mean).clamp_(0.0, 1.0)


def adjust_saturation(x: torch.Tensor, factor: torch.Tensor) -> torch.Tensor:
    if x.shape[1] == 1:
        return x
    k = _per(x, factor)
    return (k * x + (1.0 - k) * _gray(x)).clamp_(0.0, 1.0)


def adjust_hue(x: torch.Tensor, shift: torch.Tensor) -> torch.Tensor:
    """Rotate the hue by ``shift`` turns (HSV), as ``torchvision``'s adjust_hue does."""
    if x.shape[1] == 1:
        return x
    r, g, b = x.unbind(1)
    maxc, argmax = x.max(dim=1)
    minc = x.min(dim=1).values
    delta = maxc - minc
    safe = torch.where(delta > 0, delta, torch.ones_like(delta))
    hue = torch.where(
        argmax == 0,
        (g - b) / safe,
        torch.where(argmax == 1, 2.0 + (b - r) / safe, 4.0 + (r - g) / safe),
    )
    hue = torch.where(delta > 0, hue / 6.0, torch.zeros_like(hue))
    hue = torch.remainder(hue + shift.to(x.dtype).view(-1, 1, 1), 1.0)
    sat = torch.where(maxc > 0, delta / torch.where(maxc > 0, maxc, torch.ones_like(maxc)), maxc)
    # branch-free HSV -> RGB: channel n is v - v*s*clamp(min(k, 4 - k), 0, 1), k = (n + 6h) % 6
    h6 = hue.unsqueeze(1) * 6.0
    n = torch.tensor([5.0, 3.0, 1.0], dtype=x.dtype, device=x.device).view(1, 3, 1, 1)
    k = torch.remainder(n + h6, 6.0)
    ramp = torch.minimum(k, 4.0 - k).clamp_(0.0, 1.0)
    v = maxc.unsqueeze(1)
    return (v - v * sat.unsqueeze(1) * ramp).clamp_(0.0, 1.0)


_COLOR_OPS = (adjust_brightness, adjust_contrast, adjust_saturation, adjust_hue)
_IDENTITY = (1.0, 1.0, 1.0, 0.0)


def jitter(x: torch.Tensor, factors: torch.Tensor, order: torch.Tensor) -> torch.Tensor:
    """ColorJitter with per-sample factors (B, 4) and per-sample op order (B, 4)."""
    for slot in range(4):
        for op_index, op in enumerate(_COLOR_OPS):
            mask = order[:, slot] == op_index
            # skip ops that are the identity for every selected sample (e.g. hue on grayscale)
            if x.shape[1] == 1 and op_index >= 2:
                continue
            chosen = factors[:, op_index]
            if not bool(mask.any()) or bool((chosen[mask] == _IDENTITY[op_index]).all()):
                continue
            if bool(mask.all()):
                x = op(x, chosen)
            else:
                x = x.clone()
                x[mask] = op(x[mask], chosen[mask])
    return x


# --- the pair -----------------------------------------------------------------------------------


def to_float_nchw(camera: torch.Tensor, tactile: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """uint8 (B, H, W) camera and (B, H, W, 3) tactile -> float (B, C, H, W) in [0, 1]."""
    cam = camera.unsqueeze(1).to(torch.float32).div_(255.0)
    tac = tactile.permute(0, 3, 1, 2).to(torch.float32).div_(255.0)
    return cam, tac


def apply_batch(
    camera: torch.Tensor, tactile: torch.Tensor, params: Params, config: AugmentConfig
) -> tuple[torch.Tensor, torch.Tensor]:
    """Augment a batch: camera (B, H, W) uint8, tactile (B, H, W, 3) uint8, collated params.

    Runs on whatever device the images are on; returns float32 vision (B, C, S, S) and
    tactile (B, 3, S, S) in [0, 1].
    """
    device = camera.device
    p = {k: v.to(device, non_blocking=True) for k, v in params.items()}
    cam, tac = to_float_nchw(camera, tactile)
    vision = _warp(cam, p["camera_mm_per_px"], p["v_angle"], p["v_shift"], p["v_flip"], config)
    touch = _warp(
        tac,
        p["tactile_mm_per_px"],
        p["t_angle"],
        p["t_shift"],
        p["t_flip"],
        config,
        border=config.tactile_border / 255.0,
    )
    vision = blur(vision, p["v_blur"] * config.px_per_mm)
    touch = blur(touch, p["t_blur"] * config.px_per_mm)
    if config.color:
        vision = jitter(vision, p["v_color"], p["v_order"])
        touch = jitter(touch, p["t_color"], p["t_order"])
    if config.vision_channels == 3:
        vision = vision.expand(-1, 3, -1, -1)
    return vision, touch


# --- the OpenCV path (one sample, CPU workers) ------------------------------------------------


def _pixel_matrix(theta: npt.NDArray[np.float64], size: int, in_w: int, in_h: int) -> F32:
    """A normalised-coordinate ``affine_grid`` matrix as an OpenCV pixel map (out -> in), with
    ``align_corners=False`` pixel centres, so both paths sample the same points."""
    to_norm = np.array(
        [[2.0 / size, 0, 1.0 / size - 1], [0, 2.0 / size, 1.0 / size - 1], [0, 0, 1]]
    )
    to_px = np.array([[in_w / 2.0, 0, (in_w - 1) / 2.0], [0, in_h / 2.0, (in_h - 1) / 2.0]])
    full = np.vstack([theta, [0.0, 0.0, 1.0]])
    return np.asarray(to_px @ full @ to_norm, dtype=np.float32)


def _rigid(angle_deg: float, flip: bool) -> npt.NDArray[np.float64]:
    """The 2 x 2 part of :func:`_theta`'s output -> input map, in millimetres: orthogonal."""
    a = math.radians(angle_deg)
    c, s = math.cos(a), math.sin(a)
    f = -1.0 if flip else 1.0
    return np.array([[f * c, -f * s], [s, c]])


def _warp_numpy(
    image: U8,
    mm_per_px: float,
    angle: float,
    shift: F32,
    flip: bool,
    config: AugmentConfig,
    border: int = 0,
) -> U8:
    height, width = image.shape[:2]
    # the same matrix as _theta (tested equal), in numpy: torch's per-call overhead on 2 x 3
    # numbers costs more than the warp itself
    half = config.field_mm / 2.0
    (m00, m01), (m10, m11) = _rigid(angle, flip)
    sx, sy = 2.0 / (width * mm_per_px), 2.0 / (height * mm_per_px)
    tx, ty = float(shift[0]), float(shift[1])
    theta = np.array(
        [
            [sx * m00 * half, sx * m01 * half, -sx * (m00 * tx + m01 * ty)],
            [sy * m10 * half, sy * m11 * half, -sy * (m10 * tx + m11 * ty)],
        ]
    )
    matrix = _pixel_matrix(theta, config.size, width, height)
    out = cv2.warpAffine(
        image,
        matrix,
        (config.size, config.size),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=(border, border, border),
    )
    return np.asarray(out, dtype=np.uint8)


def view(
    image: U8,
    mm_per_px: float,
    config: AugmentConfig,
    angle_deg: float = 0.0,
    shift_mm: tuple[float, float] = (0.0, 0.0),
    flip: bool = False,
    border: int = 0,
) -> U8:
    """One image as the encoders see it: prescaled, then the central ``field_mm`` square (camera)
    or the sensor padded to it with ``border`` (tactile: ``config.tactile_border``), turned by
    ``angle_deg`` and shifted, ``size`` pixels.

    What task runners use at inference: the training geometry without random draws.
    """
    scaled, scaled_mm = prescale(image, mm_per_px, config)
    shift = np.asarray(shift_mm, dtype=np.float32)
    return _warp_numpy(scaled, scaled_mm, angle_deg, shift, flip, config, border)


_GRAY_W = np.array(_GRAY, dtype=np.float32)


def _gray_np(x: F32) -> F32:
    if x.ndim == 2:
        return x
    return np.asarray(x @ _GRAY_W, dtype=np.float32)


def _jitter_numpy(x: F32, factors: npt.NDArray[np.float32], order: npt.NDArray[np.int64]) -> F32:
    """Same operations as :func:`jitter`, on one HWC (or HW) float image in [0, 1]."""
    for op_index in order:
        k = float(factors[op_index])
        if k == _IDENTITY[op_index] or (x.ndim == 2 and op_index >= 2):
            continue
        if op_index == 0:
            x = x * np.float32(k)
        elif op_index == 1:
            x = np.float32(k) * x + np.float32((1.0 - k) * float(_gray_np(x).mean()))
        elif op_index == 2:
            x = np.float32(k) * x + np.float32(1.0 - k) * _gray_np(x)[..., None]
        else:
            hsv = cv2.cvtColor(x, cv2.COLOR_RGB2HSV)  # float32: hue in degrees
            hsv[..., 0] = np.remainder(hsv[..., 0] + np.float32(k * 360.0), np.float32(360.0))
            x = np.asarray(cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB), dtype=np.float32)
        np.clip(x, 0.0, 1.0, out=x)
    return x


def apply_numpy(
    camera: U8, tactile: U8, params: Params, config: AugmentConfig
) -> tuple[torch.Tensor, torch.Tensor]:
    """One prescaled pair -> float32 vision (C, S, S) and tactile (3, S, S) in [0, 1]."""
    p = {k: v.numpy() for k, v in params.items()}
    vision_u8 = _warp_numpy(
        camera,
        float(p["camera_mm_per_px"]),
        float(p["v_angle"]),
        p["v_shift"],
        bool(p["v_flip"]),
        config,
    )
    touch_u8 = _warp_numpy(
        tactile,
        float(p["tactile_mm_per_px"]),
        float(p["t_angle"]),
        p["t_shift"],
        bool(p["t_flip"]),
        config,
        config.tactile_border,
    )
    vision = vision_u8.astype(np.float32) * np.float32(1.0 / 255.0)
    touch = touch_u8.astype(np.float32) * np.float32(1.0 / 255.0)
    vision = _blur_numpy(vision, float(p["v_blur"]) * config.px_per_mm)
    touch = _blur_numpy(touch, float(p["t_blur"]) * config.px_per_mm)
    if config.color:
        vision = _jitter_numpy(vision, p["v_color"], p["v_order"])
        touch = _jitter_numpy(touch, p["t_color"], p["t_order"])
    vision_t = torch.from_numpy(np.ascontiguousarray(vision)).unsqueeze(0)
    if config.vision_channels == 3:
        vision_t = vision_t.expand(3, -1, -1)
    return vision_t, torch.from_numpy(np.ascontiguousarray(touch.transpose(2, 0, 1)))


def self_view_size(config: AugmentConfig) -> int:
    """A second view's side in pixels: two thirds of the output's, so a crop of half to four
    fifths of the field keeps about the first view's scale (0.75-1.2x) instead of being blown
    up, and costs the encoder under half a view."""
    return max(16, round(config.size * 2 / 3))


def tactile_self_view(
    tactile: U8, tactile_mm_per_px: float, params: Params, config: AugmentConfig
) -> torch.Tensor:
    """One prescaled tactile image -> the second view of :func:`self_view_params`: float32
    (3, s, s) in [0, 1], s = :func:`self_view_size`."""
    touch = _second_view(tactile, tactile_mm_per_px, params, config, config.tactile_border)
    return torch.from_numpy(np.ascontiguousarray(touch.transpose(2, 0, 1)))


def vision_self_view(
    camera: U8, camera_mm_per_px: float, params: Params, config: AugmentConfig
) -> torch.Tensor:
    """One prescaled camera image -> its second view (``modality="vision"`` parameters):
    float32 (1, s, s) in [0, 1], grayscale as the first view (the contract's, whatever
    ``vision_channels`` says), s = :func:`self_view_size`. The crop lies inside the central
    ``field_mm`` square (the first view's, less any vision offset), so no border shows at any
    angle."""
    vision = _second_view(camera, camera_mm_per_px, params, config, 0)
    return torch.from_numpy(np.ascontiguousarray(vision)).unsqueeze(0)


def _second_view(
    image: U8, mm_per_px: float, params: Params, config: AugmentConfig, border: int
) -> F32:
    p = {k: v.numpy() for k, v in params.items()}
    cropped = replace(config, field_mm=float(p["field_mm"]), size=self_view_size(config))
    warped = _warp_numpy(
        image, mm_per_px, float(p["angle"]), p["shift"], bool(p["flip"]), cropped, border
    )
    out = warped.astype(np.float32) * np.float32(1.0 / 255.0)
    return _jitter_numpy(out, p["color"], p["order"])


def normalised_grid(height: int, width: int, device: torch.device) -> torch.Tensor:
    """The pixel (or feature-map cell) centres of an h x w image in its normalised coordinates
    (``align_corners=False``, as the views are warped), as homogeneous (h, w, 3) x, y, 1: the
    points :func:`pair_correspondence`'s maps take."""
    ys = (torch.arange(height, device=device, dtype=torch.float32) * 2 + 1) / height - 1
    xs = (torch.arange(width, device=device, dtype=torch.float32) * 2 + 1) / width - 1
    y, x = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack([x, y, torch.ones_like(x)], -1)


def pair_correspondence(
    params: Params, config: AugmentConfig, tactile_w_mm: float, tactile_h_mm: float
) -> torch.Tensor:
    """Where each point of a contrastive pair's tactile view lies in its vision view, from the
    pair's drawn parameters: float32 (2, 2, 3), two ``affine_grid``-style matrices over the
    tactile view's normalised coordinates (x, y in [-1, 1], ``align_corners=False``):

    - ``[0]``: the point in the sensor's own normalised coordinates; outside [-1, 1] it is the
      padding around the 16 x 12 mm gel (``tactile_w_mm`` x ``tactile_h_mm``), no contact;
    - ``[1]``: the same physical point in the vision view's normalised coordinates; outside
      [-1, 1] it lies beyond the camera patch's crop.

    Both images are centred on the contact and share its frame (what lets a rotation of one be a
    rotation of the other), so the map is the tactile view's inverse geometry followed by the
    vision view's forward one: a turn, flip and shift, no scale. A dense cross-modal loss pairs
    each tactile cell with the vision features found there.
    """
    m_t = _rigid(float(params["t_angle"]), bool(params["t_flip"]))
    m_v = _rigid(float(params["v_angle"]), bool(params["v_flip"]))
    half = config.field_mm / 2.0
    t_t = params["t_shift"].numpy().astype(np.float64)
    t_v = params["v_shift"].numpy().astype(np.float64)
    # sensor mm = M_t (o * half - t_t); vision o = (M_v^T sensor mm + t_v) / half
    to_sensor_mm = np.hstack([m_t * half, (-m_t @ t_t)[:, None]])
    scale = np.diag([2.0 / tactile_w_mm, 2.0 / tactile_h_mm])
    to_sensor = scale @ to_sensor_mm
    to_vision = np.hstack([m_v.T @ m_t, ((t_v - m_v.T @ m_t @ t_t) / half)[:, None]])
    return torch.from_numpy(np.stack([to_sensor, to_vision]).astype(np.float32))


def stack_params(items: list[Params]) -> Params:
    return {k: torch.stack([item[k] for item in items]) for k in items[0]}


def angle_of_blob(image: torch.Tensor) -> float:
    """Direction (degrees, counter-clockwise on screen) of an image's intensity centroid from its
    centre: how tests and benchmarks read back a rotation."""
    weights = image.float().mean(dim=0) if image.ndim == 3 else image.float()
    h, w = weights.shape
    ys = torch.arange(h, dtype=torch.float32) - (h - 1) / 2
    xs = torch.arange(w, dtype=torch.float32) - (w - 1) / 2
    total = weights.sum()
    cx = float((weights.sum(0) * xs).sum() / total)
    cy = float((weights.sum(1) * ys).sum() / total)
    return math.degrees(math.atan2(-cy, cx)) % 360.0
