"""What a researcher looks at first about a checkpoint: three pictures of its held-out pairs.

- ``retrieval.png``: a dozen held-out tactile queries (rows; the contact image the network saw,
  then the query's kind), each followed by the five camera views it ranks highest among the
  draw's 100 candidates, the true one framed green, the others red.
- ``embedding_map.png``: the held-out embeddings, vision (dots) and tactile (rings), in the
  plane of their two principal components, coloured by kind of pair (by round where no ground
  truth exists); a pair whose two embeddings sit together is what retrieval needs.
- ``rotation.png``: a dozen oriented held-out pairs: the vision view, the tactile view as the
  network got it (turned by a random relative rotation), and that tactile view turned back by
  the network's prediction, which lines up with the vision view where the prediction is right;
  the true and predicted angles under each.

Drawn with OpenCV (no plotting library), from :mod:`tasks.quality`'s numbers.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt
import torch

from dataset.augment import turn_views, view
from dataset.reader import ShardReader
from tasks.quality import PairTruth
from training.data import view_config
from training.loader import LoadedCheckpoint
from training.rotation import fold_half_turn_logits

U8 = npt.NDArray[np.uint8]
TILE = 96
GAP = 4
KIND_COLOURS: dict[str, tuple[int, int, int]] = {  # BGR
    "base": (160, 160, 160),
    "object": (255, 160, 40),
    "seen": (200, 60, 220),
    "felt": (40, 200, 255),
    "unknown": (120, 200, 120),
}
HIT, MISS = (60, 200, 60), (60, 60, 230)


def _tile(image: U8, frame: tuple[int, int, int] | None = None) -> U8:
    rgb = image if image.ndim == 3 else cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
    tile = cv2.resize(rgb, (TILE, TILE), interpolation=cv2.INTER_AREA)[:, :, ::-1].copy()
    if frame is not None:
        cv2.rectangle(tile, (1, 1), (TILE - 2, TILE - 2), frame, 3)
    return np.asarray(tile, np.uint8)


def _label(tile: U8, text: str) -> U8:
    out = tile.copy()
    cv2.putText(out, text, (4, TILE - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (0, 0, 0), 3)
    cv2.putText(out, text, (4, TILE - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (255, 255, 255), 1)
    return out


def _grid(rows: list[list[U8]]) -> U8:
    width = max(len(r) for r in rows)
    sheet = np.full((len(rows) * (TILE + GAP) + GAP, width * (TILE + GAP) + GAP, 3), 40, np.uint8)
    for i, row in enumerate(rows):
        for j, tile in enumerate(row):
            y, x = GAP + i * (TILE + GAP), GAP + j * (TILE + GAP)
            sheet[y : y + TILE, x : x + TILE] = tile
    return sheet


def _views(checkpoint: LoadedCheckpoint, reader: ShardReader, index: int) -> tuple[U8, U8]:
    """The un-augmented vision view and tactile view (contact image where the checkpoint takes
    one) of one pair, as uint8 images."""
    config = view_config(checkpoint.manifest.model)
    camera, tactile, record = reader.images(index)
    if config.contact_gain is not None:
        from dataset.augment import contact_image

        tactile = contact_image(tactile, reader.no_contact_frame(index), config.contact_gain)
    v = view(camera, record.camera_mm_per_px, config)
    t = view(tactile, record.tactile_mm_per_px, config, border=config.tactile_border)
    return v, t


def retrieval_figure(
    checkpoint: LoadedCheckpoint,
    reader: ShardReader,
    indices: Sequence[int],
    vision: torch.Tensor,
    tactile: torch.Tensor,
    truth: Sequence[PairTruth],
    queries: int = 12,
    candidates: int = 100,
    seed: int = 0,
) -> U8:
    """Top-5 camera views for ``queries`` tactile queries among one seeded draw (module doc);
    felt-feature queries first where there are any (they are what retrieval is for)."""
    n = len(indices)
    pick = torch.randperm(n, generator=torch.Generator().manual_seed(seed))[: min(candidates, n)]
    order = sorted(range(len(pick)), key=lambda j: truth[int(pick[j])].kind != "felt")
    sims = tactile[pick] @ vision[pick].T
    rows: list[list[U8]] = []
    for j in order[:queries]:
        q = int(pick[j])
        _, query_view = _views(checkpoint, reader, indices[q])
        row = [_label(_tile(query_view), truth[q].kind)]
        for rank, c in enumerate(torch.argsort(sims[j], descending=True)[:5].tolist()):
            target = int(pick[c])
            camera_view, _ = _views(checkpoint, reader, indices[target])
            tile = _tile(camera_view, HIT if target == q else MISS)
            row.append(_label(tile, f"#{rank + 1}"))
        rows.append(row)
    return _grid(rows)


def embedding_map(
    vision: torch.Tensor, tactile: torch.Tensor, truth: Sequence[PairTruth], rounds: Sequence[int]
) -> U8:
    """Both modalities' embeddings in the plane of their first two principal components."""
    both = torch.cat([vision, tactile]).double()
    centred = both - both.mean(dim=0)
    _, _, basis = torch.linalg.svd(centred, full_matrices=False)
    xy = (centred @ basis[:2].T).numpy()
    size, pad = 720, 40
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    scale = (size - 2 * pad) / max(float((hi - lo).max()), 1e-9)
    points = ((xy - lo) * scale + pad).astype(int)
    points[:, 1] = size - points[:, 1]  # first component right, second up
    canvas = np.full((size, size + 200, 3), 255, np.uint8)
    known = any(t.kind != "unknown" for t in truth)
    palette = sorted(set(rounds))

    def colour(i: int) -> tuple[int, int, int]:
        if known:
            return KIND_COLOURS[truth[i].kind]
        hue = int(180 * palette.index(rounds[i]) / max(len(palette), 1))
        hsv = np.array([[[hue, 200, 220]]], dtype=np.uint8)
        bgr = np.asarray(cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR))[0, 0]
        return int(bgr[0]), int(bgr[1]), int(bgr[2])

    n = len(truth)
    for i in range(n):
        cv2.circle(canvas, tuple(points[i]), 3, colour(i), -1)
        cv2.circle(canvas, tuple(points[n + i]), 5, colour(i), 1)
    shown = {t.kind for t in truth}
    legend = (
        [kind for kind in KIND_COLOURS if kind in shown]
        if known
        else [f"round {r}" for r in palette[:20]]
    )
    for k, name in enumerate(legend):
        c = KIND_COLOURS[name] if known else colour(list(rounds).index(palette[k]))
        cv2.circle(canvas, (size + 20, 30 + 24 * k), 6, c, -1)
        cv2.putText(canvas, name, (size + 34, 35 + 24 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.5, 0, 1)
    cv2.putText(canvas, "dot: vision, ring: tactile", (size + 10, size - 20),
                cv2.FONT_HERSHEY_SIMPLEX, 0.45, 0, 1)  # fmt: skip
    return canvas


@torch.no_grad()
def rotation_figure(
    checkpoint: LoadedCheckpoint,
    reader: ShardReader,
    indices: Sequence[int],
    truth: Sequence[PairTruth],
    pairs: int = 12,
    seed: int = 0,
) -> U8:
    """Oriented held-out pairs, their tactile view turned back by the prediction (module doc)."""
    net = checkpoint.rotation
    if net is None:
        raise ValueError(f"checkpoint {checkpoint.manifest.version} has no rotation network")
    config = view_config(checkpoint.manifest.model)
    bins = checkpoint.manifest.model.rotation_bins or 18
    period = checkpoint.manifest.model.rotation_period_deg
    oriented = [i for i, t in enumerate(truth) if t.oriented] or list(range(len(truth)))
    rng = np.random.default_rng(seed)
    chosen = rng.choice(oriented, size=min(pairs, len(oriented)), replace=False)
    rows: list[list[U8]] = []
    net.eval()
    for position in chosen.tolist():
        v, t = _views(checkpoint, reader, indices[position])
        relative = float(rng.uniform(0.0, 360.0))
        vision = torch.from_numpy(v).float().div(255.0)[None, None]
        upright = torch.from_numpy(t).float().div(255.0).permute(2, 0, 1)[None]
        turned = turn_views(upright, torch.tensor([relative]), config)
        logits = net(vision, turned)
        if period == 180:  # the half-turn bin, drawn in the sense nearest the truth
            best = float(fold_half_turn_logits(logits).argmax(dim=-1)) * 360.0 / bins
            predicted = min((best, best + 180.0), key=lambda a: _turn_error(a, relative))
        else:
            predicted = float(logits.argmax(dim=-1)) * 360.0 / bins
        back = turn_views(turned, torch.tensor([-predicted]), config)
        as_u8 = [
            (x[0].permute(1, 2, 0).clamp(0, 1).numpy() * 255).astype(np.uint8)
            for x in (turned, back)
        ]
        error = _turn_error(predicted, relative)
        ok = error <= 30.0
        rows.append(
            [
                _label(_tile(v), "vision"),
                _label(_tile(as_u8[0]), f"true {relative:.0f}"),
                _label(_tile(as_u8[1], HIT if ok else MISS), f"pred {predicted:.0f}"),
            ]
        )
    # two pairs to a line: the sheet stays about square
    merged = [rows[i] + (rows[i + 1] if i + 1 < len(rows) else []) for i in range(0, len(rows), 2)]
    return _grid(merged)


def _turn_error(predicted_deg: float, true_deg: float) -> float:
    return abs((predicted_deg - true_deg + 180.0) % 360.0 - 180.0)


def write_png(path: Path, image: U8) -> str:
    path.parent.mkdir(parents=True, exist_ok=True)
    ok, buf = cv2.imencode(".png", image)
    if not ok:  # pragma: no cover
        raise RuntimeError("PNG encoding failed")
    path.write_bytes(buf.tobytes())
    return str(path)


def show_checkpoint(
    checkpoint: LoadedCheckpoint, data_dir: Path, out_dir: Path, seed: int = 0
) -> dict[str, object]:
    """The three figures and the quality report (``quality.json``) of ``checkpoint`` on the
    held-out rounds of the dataset version it was trained on, found in ``data_dir``."""
    import json

    from tasks.checkpoint_data import checkpoint_split
    from tasks.quality import embed_held_out, label_pairs, quality_report

    found = checkpoint_split(checkpoint.manifest, data_dir)
    reader, indices = found.reader, found.indices
    truth = label_pairs(reader, indices)
    vision, tactile = embed_held_out(checkpoint, reader, indices)
    rounds = [reader.refs[i].round for i in indices]
    out_dir.mkdir(parents=True, exist_ok=True)
    written = {
        "retrieval": write_png(
            out_dir / "retrieval.png",
            retrieval_figure(checkpoint, reader, indices, vision, tactile, truth, seed=seed),
        ),
        "embedding_map": write_png(
            out_dir / "embedding_map.png", embedding_map(vision, tactile, truth, rounds)
        ),
    }
    if checkpoint.rotation is not None:
        written["rotation"] = write_png(
            out_dir / "rotation.png", rotation_figure(checkpoint, reader, indices, truth, seed=seed)
        )
    report = quality_report(checkpoint, reader, indices, truth, (vision, tactile), seed=seed)
    report_path = out_dir / "quality.json"
    report_path.write_text(json.dumps(report, indent=2) + "\n")
    return {"figures": written, "report": str(report_path), "quality": report}
