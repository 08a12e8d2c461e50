"""Window embeddings of a whole overview from one fully convolutional pass per rotation.

The exact localiser (:func:`tasks.localize.patch_views`) cuts every window, turns it and runs
the vision network on it alone: 10 000 RegNet passes for the 50 cm workspace at 1 cm and four
rotations. Windows 1 cm apart overlap by most of their area, and every backbone here ends in
global average pooling followed by one linear layer, so:

- the backbone's convolutional trunk runs **once per rotation over the whole overview** (at the
  scale windows are resized to, so a window is the same pixels either way); quarter turns of the
  overview are exact, so the window at rotation r is the same image as the exact path's turned
  view;
- each window's embedding is ``normalize(fc(mean of the trunk's cells under the window)))``,
  the trunk's cells weighted by how much of each lies inside the window (windows need not sit
  on the trunk's stride), and the linear layer applied per cell first (a mean of affine maps is
  the affine map of the mean), so pooling is a small weighted sum of d-vectors.

What is not the same: inside one window pass, convolutions near the window's border see the
zero padding of the window's edge; in the dense pass they see the neighbouring surface. That is
the only difference (batch norm is folded and uses running statistics either way), and it is
measured, not assumed: ``ops/bench/bench_localize.py --agreement`` reports the distribution of
per-window cosines between the two paths and the localisation scores of both.

Only quarter turns are dense (1, 2 or 4 rotations); any other count, or a network whose trunk
cannot be split from its pooling and head, goes through the exact path.
"""

from __future__ import annotations

import math
import weakref

import numpy as np
import numpy.typing as npt
import torch
from torch import nn

from tasks.overview import Overview
from tasks.perception import Perception
from tasks.vision_batch import fast_vision_encoder, same_on_probe
from training.models import trunk_and_head

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]

CALIBRATION_WINDOWS = 32
TILE_PX = 1024  # trunk input per tile, pixels a side
TILE_MARGIN_CELLS = 0  # context around a tile's windows, trunk cells


class SplitEncoder(nn.Module):
    """A (folded, grayscale) vision encoder as trunk -> per-cell head, pooling left to the caller.

    ``cells(x)``: (B, H', W', d) the linear head applied to every cell of the trunk's map, so
    the mean of a window's cells, normalised, is that window's embedding.
    """

    def __init__(self, trunk: nn.Module, head: nn.Linear, channels_last: bool) -> None:
        super().__init__()
        self.trunk = trunk
        self.head = head
        self.channels_last = channels_last

    def cells(self, x: torch.Tensor) -> torch.Tensor:
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        fmap = self.trunk(x)
        out: torch.Tensor = self.head(fmap.permute(0, 2, 3, 1).float())
        return out

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Whole-image embeddings (B, d): what the encoder gives, for the probe."""
        return nn.functional.normalize(self.cells(x).mean(dim=(1, 2)), dim=-1)


_SPLIT: weakref.WeakKeyDictionary[nn.Module, SplitEncoder | None] = weakref.WeakKeyDictionary()


def split_encoder(perception: Perception) -> SplitEncoder | None:
    """The checkpoint's folded vision encoder split for dense use, or None where it cannot be
    (checked on a probe batch against the encoder itself, as the folded copy is)."""
    net = perception.checkpoint.vision
    if net in _SPLIT:
        return _SPLIT[net]
    fast = fast_vision_encoder(perception)
    split: SplitEncoder | None = None
    backbone = getattr(fast, "backbone", None)
    parts = trunk_and_head(backbone) if isinstance(backbone, nn.Module) else None
    if fast is not None and parts is not None:
        candidate = SplitEncoder(*parts, channels_last=True).eval()
        split = candidate if same_on_probe(candidate, net, perception, 2, 1) else None
    _SPLIT[net] = split
    return split


def quarter_turns(rotations: int) -> list[int] | None:
    """The quarter turns of ``rotations`` evenly spaced angles, or None if one is not a
    quarter turn."""
    if rotations < 1 or 4 % rotations != 0:
        return None
    return [r * 4 // rotations for r in range(rotations)]


def rotate_points(cols: F64, rows: F64, shape: tuple[int, int], turns: int) -> tuple[F64, F64]:
    """Where pixel coordinates (integers at pixel centres) land in ``np.rot90(image, turns)``.

    ``np.rot90(m)[i, j] == m[j, w - 1 - i]``: a counter-clockwise quarter turn sends (col, row)
    to (row, w - 1 - col) in an image h x w -> w x h.
    """
    h, w = shape
    for _ in range(turns % 4):
        cols, rows = rows, (w - 1) - cols
        h, w = w, h
    return cols, rows


def snapped_origins(origins: F64, cell_px: int) -> tuple[int, npt.NDArray[np.int64]]:
    """A crop offset (0 <= offset < cell_px) and, for each window origin (pixels), the index of
    the trunk cell nearest to it in the image cropped by that offset: the offset is the one
    that moves the windows least (at most half a cell each)."""
    best: tuple[float, int] | None = None
    for offset in range(cell_px):
        error = np.abs((origins - offset) / cell_px - np.rint((origins - offset) / cell_px))
        score = float(error.sum())
        if best is None or score < best[0] - 1e-9:
            best = (score, offset)
    assert best is not None
    offset = best[1]
    return offset, np.rint((origins - offset) / cell_px).astype(np.int64)


def pooled_cells(
    cells: F32, rows: npt.NDArray[np.int64], cols: npt.NDArray[np.int64], span: int
) -> F32:
    """(N, d) the mean of the ``span`` x ``span`` cells whose top-left cell is (rows, cols):
    the encoder's global pooling and head, before the final normalisation."""
    h, w = cells.shape[:2]
    rows = np.clip(rows, 0, max(0, h - span))
    cols = np.clip(cols, 0, max(0, w - span))
    step = np.arange(span)
    block = cells[
        rows[:, None, None] + step[None, :, None], cols[:, None, None] + step[None, None, :]
    ]
    out: F32 = block.mean(axis=(1, 2)).astype(np.float32)
    return out


def _unit(x: F32) -> F32:
    norm = np.linalg.norm(x, axis=-1, keepdims=True)
    out: F32 = (x / np.where(norm > 0, norm, 1.0)).astype(np.float32)
    return out


def _padded(image: U8, multiple: int) -> U8:
    """Zero-padded on the right and bottom to a multiple of the trunk's stride, so cell i
    covers exactly pixels [i * stride, (i + 1) * stride)."""
    h, w = image.shape
    ph, pw = -h % multiple, -w % multiple
    if ph == 0 and pw == 0:
        return image
    out: U8 = np.pad(image, ((0, ph), (0, pw)))
    return out


def trunk_stride(split: SplitEncoder, size: int, device: torch.device) -> int:
    """Pixels per cell of the trunk's output (the input side over the map side)."""
    with torch.inference_mode():
        cells = split.cells(torch.zeros(1, 1, size, size, device=device))
    return round(size / cells.shape[1])


def dense_patch_embeddings(
    perception: Perception,
    scaled: Overview,
    centres: F64,
    rotations: int,
    split: SplitEncoder,
    bfloat16: bool = False,
    calibration_windows: int = CALIBRATION_WINDOWS,
) -> F32:
    """(H, W, R, d) embeddings of the windows around ``centres`` at ``rotations`` quarter turns,
    from ``scaled``, an overview already at the network's scale (see the module doc).

    Each window is moved to the trunk's cell grid (at most half a cell: 2 mm for RegNet's
    32-pixel cells at 0.125 mm/px): a strided network is not shift-equivariant below its
    stride, so a window between cells would pool features of other phases than its own pass.
    ``calibration_windows`` windows (spread evenly) also run alone through the trunk; the mean
    of (alone - dense) pooled cells, the part of the window-border effect that does not depend
    on the content, is added to every window before normalising (0: no correction).
    ``bfloat16``: run the trunk under CPU autocast in bfloat16 (fast where the CPU has bf16
    matrix units; the head and pooling stay float32).
    """
    turns = quarter_turns(rotations)
    if turns is None:
        raise ValueError(f"the dense path needs 1, 2 or 4 rotations, got {rotations}")
    size = perception.config.size
    side_px = perception.field_mm / scaled.mm_per_px
    if not math.isclose(side_px, size, rel_tol=1e-3):
        raise ValueError(f"overview at {scaled.mm_per_px} mm/px is not at the network's scale")
    stride = trunk_stride(split, size, perception.device)
    if size % stride:
        raise ValueError(f"input side {size} is not a multiple of the trunk's stride {stride}")
    span = size // stride
    h, w = centres.shape[:2]
    flat = centres.reshape(-1, 2)
    pix = np.array([scaled.to_pixel(float(x), float(y)) for x, y in flat], dtype=np.float64)
    pooled = np.empty((len(flat), rotations, perception.embed_dim), np.float32)
    bias = np.zeros(perception.embed_dim, np.float32)
    for r, turn in enumerate(turns):
        turned = np.rot90(scaled.image, turn)
        tc, tr = rotate_points(pix[:, 0], pix[:, 1], scaled.image.shape[:2], turn)
        # a window centred on pixel coordinate c starts at c + 0.5 - size / 2
        dx, jx = snapped_origins(tc + 0.5 - size / 2, stride)
        dy, jy = snapped_origins(tr + 0.5 - size / 2, stride)
        image = _padded(np.ascontiguousarray(turned[dy:, dx:]), stride)
        grid_h, grid_w = image.shape[0] // stride, image.shape[1] // stride
        jy = np.clip(jy, 0, grid_h - span)
        jx = np.clip(jx, 0, grid_w - span)
        pooled[:, r] = _tiled_pooling(
            split, image, jy, jx, span, stride, perception.device, bfloat16
        )
        if r == 0 and calibration_windows > 0:
            pick = np.unique(np.linspace(0, len(flat) - 1, calibration_windows).round().astype(int))
            alone = np.stack(
                [
                    image[a * stride : a * stride + size, b * stride : b * stride + size]
                    for a, b in zip(jy[pick], jx[pick], strict=True)
                ]
            )
            alone_cells = _run_cells(split, alone, perception.device, bfloat16)
            bias = (alone_cells.mean(axis=(1, 2)) - pooled[pick, 0]).mean(axis=0)
    result: F32 = _unit(pooled + bias).reshape(h, w, rotations, -1)
    return result


def _tiled_pooling(
    split: SplitEncoder,
    image: U8,
    jy: npt.NDArray[np.int64],
    jx: npt.NDArray[np.int64],
    span: int,
    stride: int,
    device: torch.device,
    bfloat16: bool,
) -> F32:
    """Pooled cells of every window (origin cell (jy, jx), ``span`` cells a side), the trunk
    run tile by tile: a tile of about ``TILE_PX`` pixels takes the windows whose origin lies in
    its core and sees ``TILE_MARGIN_CELLS`` of context beyond them (the trunk is faster per
    pixel on tiles that fit the caches than on the whole overview at once, measured)."""
    core = max(1, TILE_PX // stride - span - 2 * TILE_MARGIN_CELLS)
    grid_h, grid_w = image.shape[0] // stride, image.shape[1] // stride
    out = np.empty((len(jy), split.head.out_features), np.float32)
    for ty in range(0, grid_h, core):
        for tx in range(0, grid_w, core):
            inside = (jy >= ty) & (jy < ty + core) & (jx >= tx) & (jx < tx + core)
            if not inside.any():
                continue
            y0, x0 = max(0, ty - TILE_MARGIN_CELLS), max(0, tx - TILE_MARGIN_CELLS)
            y1 = min(grid_h, ty + core + span - 1 + TILE_MARGIN_CELLS)
            x1 = min(grid_w, tx + core + span - 1 + TILE_MARGIN_CELLS)
            tile = image[y0 * stride : y1 * stride, x0 * stride : x1 * stride]
            cells = _run_cells(split, tile, device, bfloat16)
            out[inside] = pooled_cells(cells, jy[inside] - y0, jx[inside] - x0, span)
    return out


def _run_cells(split: SplitEncoder, images: U8, device: torch.device, bfloat16: bool) -> F32:
    """Per-cell head outputs of one image (H, W) -> (H', W', d) or a batch (B, H, W) ->
    (B, H', W', d)."""
    batch = images[None] if images.ndim == 2 else images
    x = torch.from_numpy(np.ascontiguousarray(batch))[:, None].to(device).float().div_(255.0)
    with torch.inference_mode(), torch.autocast("cpu", torch.bfloat16, enabled=bfloat16):
        out: F32 = split.cells(x).float().cpu().numpy()
    return out[0] if images.ndim == 2 else out
