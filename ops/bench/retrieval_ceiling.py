"""How well could any encoder retrieve held-out pairs of a sim dataset, and how well does one?

    .venv/bin/python ops/bench/retrieval_ceiling.py --data DATA [--version ID] [--rounds R ...]
        [--candidates 100] [--draws 50] [--checkpoint REGISTRY/VERSION]

Every held-out pair is labelled from the sim's ground truth (the scene its shards recorded) by
what lies under its tactile footprint (``tasks.quality``: base cloth, inside one homogeneous
object, seen but not felt, felt feature; and whether it carries an orientation cue). The
ceiling: among ``--candidates`` pairs drawn at random, a query whose look-alike group has g
members can be ranked first with probability at most 1/g (top-5: 5/g); pairs that are not
look-alikes count as perfectly retrievable, a generous bound.

With ``--checkpoint`` the checkpoint is scored by the same protocol (its validation views, the
same seeded draws), per kind of pair beside the ceiling, and its rotation network on the
held-out pairs overall and on the oriented ones (``tasks.quality.quality_report``).
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path

import torch

from dataset.versions import DatasetStore
from tasks.quality import (
    KINDS,
    embed_held_out,
    feature_counts,
    label_pairs,
    quality_report,
    retrieval_by_kind,
)
from training.loader import load_checkpoint_dir


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--version", default="latest", help="dataset version (default: latest)")
    parser.add_argument("--rounds", type=int, nargs="+", help="rounds to score (default: held out)")
    parser.add_argument("--candidates", type=int, default=100)
    parser.add_argument("--draws", type=int, default=50)
    parser.add_argument("--checkpoint", type=Path, help="a checkpoint directory, REGISTRY/vNNNN")
    args = parser.parse_args()

    store = DatasetStore(args.data)
    manifest = store.resolve(args.version)
    reader = store.reader(manifest)
    rounds = args.rounds or manifest.splits.test
    indices = reader.indices_of_rounds(rounds)
    if args.checkpoint is not None:
        checkpoint = load_checkpoint_dir(args.checkpoint)
        embeddings = embed_held_out(checkpoint, reader, indices)
        truth = label_pairs(reader, indices)
        report = quality_report(
            checkpoint, reader, indices, truth, embeddings, args.candidates, args.draws
        )
        print(json.dumps({"dataset": manifest.id, "rounds": rounds, **report}, indent=2))
        return
    truth = label_pairs(reader, indices)
    # no encoder: a random embedding scores the chance line, the truth gives the ceiling
    noise = torch.nn.functional.normalize(torch.randn(len(indices), 8), dim=1)
    by_kind = retrieval_by_kind(noise, noise.roll(1, 0), truth, args.candidates, args.draws)
    shares = Counter(t.kind for t in truth)
    print(
        json.dumps(
            {
                "dataset": manifest.id,
                "rounds": rounds,
                "pairs": len(indices),
                "shares": {kind: shares[kind] / len(indices) for kind in KINDS},
                "oriented_share": sum(t.oriented for t in truth) / len(indices),
                "pairs_per_feature_kind": feature_counts(reader, indices),
                "candidates": args.candidates,
                "ceiling": {
                    kind: {k: v for k, v in row.items() if k.startswith(("ceiling", "share"))}
                    for kind, row in by_kind.items()
                },
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
