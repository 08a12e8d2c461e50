"""How far a checkpoint moves a held-out pair under each paste: the pasted-pair diagnostic of
BENCHMARKS.md.

The pasted pairs of ``[training.loss] paste_share`` (``dataset.paste.with_pasted``) are each the
hard negative of the pair they were made from, so the number to read is how alike the encoders
still find the two: the cosine of a pair's embedding to its pasted copy's, per encoder, over
``--pairs`` held-out pairs (default 256, drawn once with seed 0 from the checkpoint's held-out
rounds), unturned views, a disc of ``--radius-mm`` (2) at the salient point, under three forms
of paste: the donor's disc (``patch``), its relief alone (``relief``), and its relief from the
strongest donors (``relief, strongest``: the form the margin runs train with). Beside them, the
cosine of two different held-out pairs' tactile embeddings, the floor those figures read against.
A checkpoint that tells a pasted copy from its pair reads well below 1; one that ignores the
disc, near 1. Printed: one block a registry, median (10th-90th percentile).

Usage: .venv/bin/python ops/bench/paste_gap.py --data DATA --registry DATA/checkpoints [R2 ...]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np
import numpy.typing as npt
import torch
from checkpoint_pairs import checkpoint_pairs

from dataset.paste import with_pasted
from tasks.perception import Perception

FORMS: dict[str, tuple[bool, bool]] = {  # name: (relief_only, strongest)
    "patch": (False, False),
    "relief": (True, False),
    "relief, strongest": (True, True),
}


def spread(values: npt.NDArray[np.float32]) -> str:
    return (
        f"{np.median(values):.3f} ({np.quantile(values, 0.1):.3f}-{np.quantile(values, 0.9):.3f})"
    )


def held_out_views(
    perception: Perception, data: Path, pairs: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``pairs`` held-out pairs of the checkpoint's dataset as its encoders see them, with the
    correspondence that pasting needs."""
    views = checkpoint_pairs(
        perception, data, "test", pairs, tool="paste_gap", minimum=2, correspondence=True
    )
    items = [views[i] for i in range(len(views))]
    return (
        torch.stack([item["vision"] for item in items]),
        torch.stack([item["tactile"] for item in items]),
        torch.stack([item["correspondence"] for item in items]),
    )


def report(registry: str, data: Path, pairs: int, radius_mm: float) -> list[str]:
    with tempfile.TemporaryDirectory() as cache:
        perception = Perception.from_registry(registry, "latest", Path(cache))
        checkpoint = perception.checkpoint
        vision, tactile, correspondence = held_out_views(perception, data, pairs)
        lines = [f"{registry} ({checkpoint.manifest.version}, {len(vision)} held-out pairs)"]
        with torch.inference_mode():
            base_v, base_t = checkpoint.vision(vision), checkpoint.tactile(tactile)
            for name, (relief_only, strongest) in FORMS.items():
                pasted = with_pasted(
                    vision,
                    tactile,
                    correspondence,
                    1.0,
                    radius_mm,
                    salient=True,
                    relief_only=relief_only,
                    strongest=strongest,
                    generator=torch.Generator().manual_seed(1),
                )
                n, recipients = len(vision), pasted.recipients
                cos_t = (checkpoint.tactile(pasted.tactile[n:]) * base_t[recipients]).sum(1)
                cos_v = (checkpoint.vision(pasted.vision[n:]) * base_v[recipients]).sum(1)
                lines.append(
                    f"  {name:18s} tactile {spread(cos_t.numpy())}  vision {spread(cos_v.numpy())}"
                )
            half = len(base_t) // 2
            others = (base_t[:half] * base_t[half : 2 * half]).sum(1).numpy()
        lines.append(f"  tactile, two other pairs: {np.median(others):.3f}")
        return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, required=True, help="data directory of the dataset")
    parser.add_argument("--registry", nargs="+", required=True, help="checkpoint registries")
    parser.add_argument("--pairs", type=int, default=256, help="held-out pairs (default 256)")
    parser.add_argument("--radius-mm", type=float, default=2.0, help="disc radius (default 2)")
    parser.add_argument("--threads", type=int, default=2, help="torch threads (default 2)")
    args = parser.parse_args(argv)
    if args.pairs < 2:
        parser.error("--pairs must be >= 2")
    torch.set_num_threads(args.threads)
    for registry in args.registry:
        print("\n".join(report(registry, args.data, args.pairs, args.radius_mm)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
