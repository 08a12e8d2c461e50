"""A checkpoint's quality on its dataset's held-out rounds: the project's one protocol.

DESIGN.md ("Checkpoints"): retrieval among 100 held-out pairs drawn at random (seeded) from the
held-out rounds, both directions, overall and per kind of pair beside the ground-truth ceiling;
rotation within one bin on held-out pairs with an orientation cue and overall.

Kinds of pair come from the sim's ground truth, rebuilt from the scene each shard recorded
(:func:`hardware.sim.scenes.round_surface`), by what lies under the tactile footprint:

- ``base``: nothing but the base cloth that covers the table;
- ``object``: wholly inside one homogeneous region (a cloth panel, towel or foam block);
- ``seen``: unique only through a print over such an interior (seen, not felt);
- ``felt``: anything the gel feels (an edge, seam, thread, button, wrinkle, knot...).

``base`` and ``object`` pairs look and feel alike within their region of one round's surface by
construction (each round lays out its own base cloth and objects), so the
best any encoder can do for such a query is a random pick among the members of its region in
the draw: the ceiling of a query whose group has g members among the N candidates is
min(1, k / g) at top-k. Every other pair counts as perfectly retrievable, a generous bound
(two stretches of one seam look alike too). A pair is *oriented* where its footprint holds a
line feature (seam, thread, cable, zipper, towel edge) or the edge of a homogeneous region: the
pairs on which a relative rotation can be read at all.

Without ground truth (a real rig's data, imported data) every pair is of kind ``unknown`` and
no ceiling or oriented subset is given.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from torch.utils.data import DataLoader

from dataset.reader import ShardReader
from dataset.torch_datasets import ContrastivePairs, RotationPairs
from hardware.sim.scenes import round_surface
from hardware.sim.surface import Surface
from training.data import view_config
from training.loader import LoadedCheckpoint
from training.metrics import circular_bin_distance, embed_pairs, retrieval_ranks
from training.rotation import predicted_bins

HOMOGENEOUS = {"fabric", "towel", "foam"}  # interiors that repeat; everything else is a feature
LINE_KINDS = {"seam", "thread", "cable", "zipper", "towel_edge"}
FOOTPRINT_M = (0.012, 0.016)  # tactile view, tool x by tool y
KINDS = ("base", "object", "seen", "felt")
F32 = npt.NDArray[np.float32]


@dataclass(frozen=True)
class PairTruth:
    kind: str  # base | object | seen | felt | unknown
    group: str  # look-alike group: one id per homogeneous region, unique otherwise
    oriented: bool


def footprint_points(x: float, y: float, yaw: float, n: int = 9) -> tuple[F32, F32]:
    """An n x n grid over the tactile footprint centred at (x, y), turned by ``yaw``."""
    u = np.linspace(-FOOTPRINT_M[0] / 2, FOOTPRINT_M[0] / 2, n, dtype=np.float32)
    v = np.linspace(-FOOTPRINT_M[1] / 2, FOOTPRINT_M[1] / 2, n, dtype=np.float32)
    uu, vv = np.meshgrid(u, v)
    c, s = np.float32(np.cos(yaw)), np.float32(np.sin(yaw))
    xs = np.float32(x) + c * uu.ravel() - s * vv.ravel()
    ys = np.float32(y) + s * uu.ravel() + c * vv.ravel()
    return xs, ys


def truth_at(surface: Surface, x: float, y: float, yaw: float, index: int) -> PairTruth:
    """What lies under a footprint (module docstring)."""
    xs, ys = footprint_points(x, y, yaw)
    under = [(f, f.contains(xs, ys)) for f in surface.features]
    under = [(f, inside) for f, inside in under if bool(inside.any())]
    oriented = any(
        f.kind in LINE_KINDS or (f.kind in HOMOGENEOUS and not bool(inside.all()))
        for f, inside in under
    )
    if not under:
        return PairTruth("base", "base", oriented)
    features = [f for f, _ in under]
    one_region = len({f.id for f in features}) == 1 and all(f.kind in HOMOGENEOUS for f in features)
    if one_region and all(bool(inside.all()) for _, inside in under):
        return PairTruth("object", f"object-{features[0].id}", oriented)
    felt = [(f, inside) for f, inside in under if f.kind != "print"]
    interior = all(f.kind in HOMOGENEOUS and bool(inside.all()) for f, inside in felt)
    kind = "seen" if len({f.id for f, _ in felt}) <= 1 and interior else "felt"
    return PairTruth(kind, f"unique-{index}", oriented)


def _round_surface(reader: ShardReader, index: int) -> Surface | None:
    """The sim surface sample ``index`` was taken on, rebuilt from its shard's record; None
    where the shard is not the sim's or the rebuilt layout is not the one it recorded."""
    ref = reader.refs[index]
    shard = reader.shards[ref.shard]
    if shard.rig is None or shard.rig.clock != "sim" or shard.round is None:
        return None
    surface = round_surface(shard.rig.sim_scene, shard.round.seed)
    return surface if surface.description == shard.round.surface else None


def _footprints(
    reader: ShardReader, indices: Sequence[int]
) -> Iterator[tuple[int, Surface | None, float, float, float]]:
    """Each pair's sim surface (None where it has no truth) and tactile pose x, y, yaw."""
    surfaces: dict[int, Surface | None] = {}
    for index in indices:
        round_index = reader.refs[index].round
        if round_index not in surfaces:
            surfaces[round_index] = _round_surface(reader, index)
        record = reader.record(index)
        pose = record.tactile_pose
        surface = surfaces[round_index] if record.poses_known else None
        yield index, surface, pose.x, pose.y, pose.yaw


def feature_counts(reader: ShardReader, indices: Sequence[int]) -> dict[str, int]:
    """How many pairs have each kind of feature under their footprint (a pair on a button on
    a garment counts for both), and how many lie on nothing but the base cloth."""
    counts: Counter[str] = Counter()
    for _, surface, x, y, yaw in _footprints(reader, indices):
        if surface is None:
            counts["unknown"] += 1
            continue
        xs, ys = footprint_points(x, y, yaw)
        kinds = {f.kind for f in surface.features if bool(f.contains(xs, ys).any())}
        counts.update(kinds or {"base cloth only"})
    return dict(sorted(counts.items(), key=lambda kv: -kv[1]))


def label_pairs(reader: ShardReader, indices: Sequence[int]) -> list[PairTruth]:
    """The truth of each pair, where its shards came from the sim rig (``unknown`` otherwise).

    Look-alike groups are per round: each round lays out its own base cloth and objects (and
    feature ids restart on every surface), so two rounds' base cloths are told apart."""
    out: list[PairTruth] = []
    for index, surface, x, y, yaw in _footprints(reader, indices):
        if surface is None:
            out.append(PairTruth("unknown", f"unique-{index}", False))
            continue
        truth = truth_at(surface, x, y, yaw, index)
        if truth.kind in ("base", "object"):
            truth = PairTruth(
                truth.kind, f"round-{reader.refs[index].round}-{truth.group}", truth.oriented
            )
        out.append(truth)
    return out


# --- retrieval ---------------------------------------------------------------------------------


def embed_held_out(
    checkpoint: LoadedCheckpoint, reader: ShardReader, indices: Sequence[int]
) -> tuple[torch.Tensor, torch.Tensor]:
    """Vision and tactile embeddings of the pairs, as the checkpoint's validation saw them."""
    spec = checkpoint.manifest.model
    pairs = ContrastivePairs(reader, indices, config=view_config(spec))
    batches = DataLoader(pairs, batch_size=128, shuffle=False)
    for net in (checkpoint.vision, checkpoint.tactile):
        net.eval()
    return embed_pairs(
        checkpoint.vision, checkpoint.tactile, batches, spec.input_size, torch.device("cpu")
    )


def retrieval_by_kind(
    vision: torch.Tensor,
    tactile: torch.Tensor,
    truth: Sequence[PairTruth],
    candidates: int = 100,
    draws: int = 50,
    seed: int = 0,
) -> dict[str, dict[str, float]]:
    """Top-1/top-5 both ways among random draws of ``candidates`` (the trainer's draws: the
    same seed gives the same groups), per kind of query and overall, with the ceiling."""
    n = vision.shape[0]
    group = min(candidates, n)
    generator = torch.Generator().manual_seed(seed)
    sums: dict[str, dict[str, float]] = {}
    for _ in range(draws if group < n else 1):
        pick = torch.randperm(n, generator=generator)[:group]
        v2t = retrieval_ranks(vision[pick], tactile[pick])
        t2v = retrieval_ranks(tactile[pick], vision[pick])
        members = Counter(truth[int(i)].group for i in pick)
        for j, i in enumerate(pick.tolist()):
            pair = truth[i]
            g = members[pair.group]
            for kind in ("all", pair.kind):
                row = sums.setdefault(kind, {})
                row["queries"] = row.get("queries", 0.0) + 1
                for k in (1, 5):
                    hits = {
                        f"v2t_top{k}": float(int(v2t[j]) < k),
                        f"t2v_top{k}": float(int(t2v[j]) < k),
                        f"ceiling_top{k}": min(1.0, k / g),
                    }
                    for key, value in hits.items():
                        row[key] = row.get(key, 0.0) + value
    out: dict[str, dict[str, float]] = {}
    total = sums["all"]["queries"]
    for kind, row in sums.items():
        queries = row.pop("queries")
        out[kind] = {key: value / queries for key, value in row.items()}
        out[kind]["share"] = queries / total
        if kind == "unknown" or all(t.kind == "unknown" for t in truth):
            out[kind].pop("ceiling_top1", None)
            out[kind].pop("ceiling_top5", None)
    return out


# --- rotation ----------------------------------------------------------------------------------


@torch.no_grad()
def rotation_predictions(
    checkpoint: LoadedCheckpoint, reader: ShardReader, indices: Sequence[int], seed: int = 0
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(predicted bin, true bin, true relative angle in degrees) per held-out pair: each pair
    turned by a relative rotation drawn from ``seed`` (the checkpoint's validation views).
    Bins of a network trained modulo 180 degrees are on the half turn, predicted and true."""
    net = checkpoint.rotation
    if net is None:
        raise ValueError(f"checkpoint {checkpoint.manifest.version} has no rotation network")
    spec = checkpoint.manifest.model
    pairs = RotationPairs(reader, indices, config=view_config(spec), seed=seed)
    net.eval()
    predicted, labels, angles = [], [], []
    for batch in DataLoader(pairs, batch_size=64, shuffle=False):
        logits = net(batch["vision"][:, :1], batch["tactile"])
        best, label, _ = predicted_bins(logits, batch["label"], spec.rotation_period_deg)
        predicted.append(best)
        labels.append(label)
        angles.append(batch["relative_deg"])
    return torch.cat(predicted), torch.cat(labels), torch.cat(angles)


def rotation_accuracy_by_truth(
    predicted: torch.Tensor,
    labels: torch.Tensor,
    truth: Sequence[PairTruth],
    bins: int,
    period_deg: int = 360,
) -> dict[str, float]:
    """Within one bin, overall and on oriented pairs; also modulo 180 degrees (a seam or a
    cable reads the same turned half way round, and edge following resolves that itself).
    A network trained modulo 180 degrees (bins on the half turn) has the modulo-180 figures
    only: over the full turn it does not say."""
    oriented = torch.tensor([t.oriented for t in truth], dtype=torch.bool)
    if period_deg == 180:
        half_turn = circular_bin_distance(predicted.long(), labels.long(), bins // 2)
        distance = None
    else:
        distance = circular_bin_distance(predicted.long(), labels.long(), bins)
        half = bins // 2
        half_turn = torch.minimum(distance, (half - distance).abs()) if bins % 2 == 0 else distance
    result = {
        "rotation_within1_mod180": float((half_turn <= 1).float().mean()),
        "pairs": float(len(truth)),
    }
    if distance is not None:
        result["rotation_within1"] = float((distance <= 1).float().mean())
    if bool(oriented.any()):
        result["oriented_within1_mod180"] = float((half_turn[oriented] <= 1).float().mean())
        result["oriented_pairs"] = float(oriented.sum())
        if distance is not None:
            result["oriented_within1"] = float((distance[oriented] <= 1).float().mean())
    return result


def quality_report(
    checkpoint: LoadedCheckpoint,
    reader: ShardReader,
    indices: Sequence[int],
    truth: Sequence[PairTruth],
    embeddings: tuple[torch.Tensor, torch.Tensor],
    candidates: int = 100,
    draws: int = 50,
    seed: int = 0,
) -> dict[str, Any]:
    """Retrieval by kind and rotation by truth on ``indices`` (the held-out pairs), from their
    :func:`label_pairs` truth and :func:`embed_held_out` embeddings (which the figures use too)."""
    v, t = embeddings
    report: dict[str, Any] = {
        "version": checkpoint.manifest.version,
        "pairs": len(indices),
        "kinds": dict(Counter(p.kind for p in truth)),
        "oriented": sum(p.oriented for p in truth),
        "retrieval": retrieval_by_kind(v, t, truth, candidates, draws, seed),
        "candidates": min(candidates, len(indices)),
        "draws": draws,
    }
    if checkpoint.rotation is not None:
        predicted, labels, _ = rotation_predictions(checkpoint, reader, indices, seed)
        bins = checkpoint.manifest.model.rotation_bins or 18
        period = checkpoint.manifest.model.rotation_period_deg
        report["rotation"] = rotation_accuracy_by_truth(predicted, labels, truth, bins, period)
    return report
