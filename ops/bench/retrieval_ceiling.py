"""How well could any encoder retrieve held-out pairs of a sim dataset? A generous ceiling.

    .venv/bin/python ops/bench/retrieval_ceiling.py --data DATA [--rounds 5] [--candidates 100]

The sim surfaces are rebuilt from each round's seed (checked against the description the shard
recorded), and every held-out pair is labelled by what lies under its tactile footprint. Pairs
whose footprint covers only the interior of one homogeneous region (the bare base cloth, one
fabric patch, one towel, one foam block) look and feel alike by construction (DESIGN.md: "many
locations that look and feel alike"): an encoder can at best rank the right one at random among
the candidates of the same region. Every other pair (on an edge, seam, thread, button, print...)
is counted as perfectly retrievable, which no rotation-invariant 8-d embedding achieves either
(two stretches of one seam look alike), so the figures are upper bounds.

Top-k among N: draw N candidates from the held-out pairs (as validation does), and for a query
whose group has g members among them the best possible hit rate is min(1, k / g).
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path

import numpy as np

from dataset.reader import ShardReader, index_shard
from hardware.sim.scenes import build_surface
from hardware.sim.surface import Surface
from schemas.shards import SHARD_DIR
from schemas.sim import SceneConfig

HOMOGENEOUS = {"fabric", "towel", "foam"}  # interiors that repeat; everything else is a feature
FOOTPRINT_M = (0.012, 0.016)  # tactile view, tool x by tool y


def footprint_points(x: float, y: float, yaw: float, n: int = 9) -> tuple[np.ndarray, np.ndarray]:
    u = np.linspace(-FOOTPRINT_M[0] / 2, FOOTPRINT_M[0] / 2, n, dtype=np.float32)
    v = np.linspace(-FOOTPRINT_M[1] / 2, FOOTPRINT_M[1] / 2, n, dtype=np.float32)
    uu, vv = np.meshgrid(u, v)
    c, s = np.float32(np.cos(yaw)), np.float32(np.sin(yaw))
    xs = np.float32(x) + c * uu.ravel() - s * vv.ravel()
    ys = np.float32(y) + s * uu.ravel() + c * vv.ravel()
    return xs, ys


def group_of(surface: Surface, x: float, y: float, yaw: float, index: int) -> str:
    """The look-alike group of a footprint: a homogeneous region's id, or unique."""
    xs, ys = footprint_points(x, y, yaw)
    under = [f for f in surface.features if bool(f.contains(xs, ys).any())]
    if not under:
        return "base"
    ids = {f.id for f in under}
    if len(ids) == 1 and all(f.kind in HOMOGENEOUS for f in under):
        full = all(bool(f.contains(xs, ys).all()) for f in under)
        if full:
            return f"object-{under[0].id}"
    return f"unique-{index}"


def ceiling(groups: list[str], candidates: int, draws: int, seed: int) -> dict[str, float]:
    rng = np.random.default_rng(seed)
    labels = np.array(groups)
    top1, top5 = [], []
    for _ in range(draws):
        pick = labels[rng.choice(len(labels), size=min(candidates, len(labels)), replace=False)]
        counts = Counter(pick.tolist())
        g = np.array([counts[label] for label in pick], dtype=np.float64)
        top1.append(float(np.minimum(1.0, 1.0 / g).mean()))
        top5.append(float(np.minimum(1.0, 5.0 / g).mean()))
    return {"top1": float(np.mean(top1)), "top5": float(np.mean(top5))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--rounds", type=int, nargs="+", help="held-out rounds (default: all)")
    parser.add_argument("--candidates", type=int, default=100)
    parser.add_argument("--draws", type=int, default=200)
    args = parser.parse_args()

    paths = sorted((args.data / SHARD_DIR).glob("*.mcap"))
    indexes = [index_shard(p, i) for i, p in enumerate(paths)]
    reader = ShardReader(indexes)
    surfaces: dict[int, Surface] = {}
    for index in indexes:
        meta = index.round
        if meta is None or meta.round in surfaces:
            continue
        surface = build_surface(SceneConfig(preset="random", seed=meta.seed))
        if surface.description != meta.surface:
            raise SystemExit(f"round {meta.round}: rebuilt surface differs from the recorded one")
        surfaces[meta.round] = surface
    rounds = set(args.rounds) if args.rounds else set(surfaces)
    groups: list[str] = []
    for i in range(len(reader)):
        _, _, record = reader.images(i)
        if record.round not in rounds:
            continue
        pose = record.tactile_pose
        groups.append(group_of(surfaces[record.round], pose.x, pose.y, pose.yaw, i))
    kinds = Counter(g.split("-")[0] for g in groups)
    result = {
        "pairs": len(groups),
        "rounds": sorted(rounds),
        "share_base_cloth": kinds["base"] / len(groups),
        "share_homogeneous_object": kinds["object"] / len(groups),
        "share_feature": kinds["unique"] / len(groups),
        "candidates": args.candidates,
        "ceiling": ceiling(groups, args.candidates, args.draws, seed=0),
    }
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
