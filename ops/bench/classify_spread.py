"""How much Table IV (towel classification) moves with its scenes, and what the embedding holds.

Table IV as ``ssvtp eval --seed k`` runs it (``tasks.classify.evaluate_classification`` on the
towels scenes from ``tasks.evaluate.passive_seed(k)``: two test scenes, one canonical scene, 108
queries), for k = 0 .. ``--seeds`` - 1, one line a seed and the mean and spread of each class.
The classifier stands on 4 canonical camera images a class from one scene, so one seed says
little: compare checkpoints by the mean.

``--pairings`` adds, per seed, a k-NN (k = 5, cosine) with 20 canonical points a class on the
canonical scene (no augmentation) queried by 18 points a class on each test scene, in the four
pairings of the modalities: whether the embedding tells corners from edges at all, within a
modality as well as across (the protocol's is tactile queries against vision canonicals).
With ``--centred`` each modality's embeddings lose that modality's mean over the canonical
points (the same points in both, so the difference of the two means is the gap between the
modalities there) and are normalised again before the k-NN: whether what the cross-modal
pairings miss is an offset between the modalities rather than a class the embedding lacks. It
prints the gap's length, its cosine with the corner-minus-edge direction of each modality, the
cosine between those two directions, and the gap's share of the camera's corner-to-edge distance.

``--train-gap centre`` runs everything on the checkpoint with each encoder's mean embedding over
``--train-pairs`` (2000) training pairs of its dataset (``--data``, drawn once with seed 0,
validation views) removed and its output normalised again; ``--train-gap shift`` moves the
tactile embeddings by the gap alone (tactile mean minus vision mean) and leaves vision as it is.
Whether a correction stored with a checkpoint, from its own training data, would close the gap
that the cross-modal tasks see.

``--probe`` asks where a corner is told from an edge, if anywhere: a logistic regression,
corner against edge, on each encoder's pooled trunk features and on its embedding, fitted on 24
points a class on each of the towels scenes of ``--seed 0`` (three scenes) and scored on those
of ``--seed 1`` (two other scenes). Chance is 50 %.

``--towels`` asks what sets the offset between the modalities that Table IV meets: 16 corner
and 16 edge points on each towels scene of the ``--seeds`` (the test scenes and the canonical
one), pressed and seen as in ``--pairings``. For each modality, the length of its
corner-minus-edge axis (the difference of the class means) and each class's spread along it
(d' = 1 / that spread, in axis lengths); then, per class, the tactile-minus-camera offset along
the camera's axis (0.5 puts a class's tactile points on the other class's camera mean): its mean
and spread, the share of its variance between scenes and between towels beside the share that
noise would give groups of those sizes, and its correlation with the towel's albedo, weave
period and how its nearest side faces the room light (camera.LIGHT_AZIMUTH; the camera casts no
shadows).

Usage: .venv/bin/python ops/bench/classify_spread.py --registry DATA/checkpoints [--seeds 5]
           [--pairings [--centred]] [--probe] [--towels] [--train-gap centre|shift --data DATA]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import statistics
import sys
import tempfile
from pathlib import Path

import numpy as np
import numpy.typing as npt
import torch
import torch.nn.functional as F  # noqa: N812
from checkpoint_pairs import checkpoint_pairs

from hardware.registry import Rig
from hardware.sim.camera import LIGHT_AZIMUTH
from hardware.sim.surface import Towel
from hardware.sim.world import SimWorld
from tasks.classify import (
    CANONICAL_SALT,
    CLASSES,
    QUERY_SALT,
    LabelledPoint,
    evaluate_classification,
    labelled_points,
)
from tasks.evaluate import passive_seed
from tasks.motion import look_at
from tasks.perception import Perception, trial_background
from tasks.scene import make_scene_rig
from tasks.touch import press

F32 = npt.NDArray[np.float32]
TEST_SCENES = 2  # ssvtp eval's classification_scenes
PAIRING_CANONICAL = 20
PAIRING_QUERIES = 18
PAIRING_K = 5
PAIRING_STREAM, PROBE_STREAM = 2, 3  # the presses' yaw streams (the figures in BENCHMARKS.md)
PROBE_PER_CLASS = 24
PROBE_STEPS = 3000
PROBE_L2 = 1e-2
TOWEL_CLASSES = ("corner", "edge")
TOWEL_PER_CLASS = 16
TOWEL_STREAM = 4
PROBE_COLUMNS = ("tactile trunk", "tactile embedding", "vision trunk", "vision embedding")


def table_iv(perception: Perception, seed: int) -> dict[str, float]:
    result = evaluate_classification(perception, seed=seed, scenes=TEST_SCENES)
    row = {c: 100.0 * (result.per_class[c]["accuracy"] or 0.0) for c in CLASSES}
    row["overall"] = 100.0 * (result.accuracy or 0.0)
    return row


def point_features(
    perception: Perception, seed: int, counts: dict[str, int], salt: int, stream: int
) -> tuple[dict[str, F32], list[str]]:
    """For ``counts[label]`` labelled points a class on one towels scene (pressed at a yaw drawn
    from ``default_rng([salt, seed, stream])``): each encoder's pooled trunk features and
    embedding (``PROBE_COLUMNS``), and the points' labels."""
    rig = make_scene_rig("towels", seed)
    points = labelled_points(rig, counts, seed, salt)
    columns = features_at(perception, rig, points, np.random.default_rng([salt, seed, stream]))
    return columns, [p.label for p in points]


def features_at(
    perception: Perception, rig: Rig, points: list[LabelledPoint], rng: np.random.Generator
) -> dict[str, F32]:
    """Each encoder's pooled trunk features and embedding (``PROBE_COLUMNS``) at ``points``,
    pressed at the collector's yaw range, drawn from ``rng``."""
    columns: dict[str, list[F32]] = {name: [] for name in PROBE_COLUMNS}
    nets = perception.checkpoint
    rig.connect()
    try:
        background = trial_background(perception, rig, (points[0].x, points[0].y), 0.0)
        for p in points:
            touch = press(rig, p.x, p.y, float(rng.uniform(0.0, math.pi / 4)))
            tactile = perception.tactile_view(
                touch.tactile.image, touch.tactile.mm_per_px, background=background
            )
            camera = look_at(rig, p.x, p.y)
            vision = perception.vision_view(camera.image, camera.mm_per_px)
            with torch.inference_mode():
                t_emb, t_pool = nets.tactile(perception._tactile_tensor([tactile]), pooled=True)
                v_emb, v_pool = nets.vision(perception._vision_tensor([vision]), pooled=True)
            for name, value in zip(PROBE_COLUMNS, (t_pool, t_emb, v_pool, v_emb), strict=True):
                columns[name].append(value[0].numpy())
    finally:
        rig.disconnect()
    return {name: np.stack(rows) for name, rows in columns.items()}


def knn_accuracy(
    queries: F32, query_labels: list[str], canon: F32, canon_labels: list[str]
) -> dict[str, float]:
    nearest = np.argsort(-(queries @ canon.T), axis=1)[:, :PAIRING_K]
    labels = np.asarray(canon_labels)
    truth = np.asarray(query_labels)
    predicted = []
    for row in nearest:
        values, counts = np.unique(labels[row], return_counts=True)
        predicted.append(values[np.argmax(counts)])
    hits = np.asarray(predicted) == truth
    out = {c: 100.0 * float(hits[truth == c].mean()) for c in CLASSES}
    out["overall"] = 100.0 * float(hits.mean())
    return out


def unit_rows(x: F32) -> F32:
    norms: F32 = np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-12)
    return (x / norms).astype(np.float32)


def gap_line(canon_t: F32, canon_v: F32, canon_l: list[str]) -> str:
    """The modality gap on the canonical points, against each modality's corner-edge axis."""
    labels = np.asarray(canon_l)
    gap = canon_t.mean(0) - canon_v.mean(0)
    parts = [f"gap |mean tactile - mean vision| {np.linalg.norm(gap):.3f}"]
    axes = {}
    for name, x in (("tactile", canon_t), ("vision", canon_v)):
        axis = corner_edge_axis(x, labels)
        axes[name] = axis
        parts.append(f"cosine with the {name} corner-minus-edge axis {_cosine(gap, axis):+.3f}")
    # whether the two modalities lay corner and edge out along one direction, and how far along
    # the camera's axis the tactile points sit shifted (0.5 of it moves a class onto the other)
    vision_axis = axes["vision"]
    along = float(gap @ vision_axis) / max(float(vision_axis @ vision_axis), 1e-12)
    parts.append(f"the two axes' cosine {_cosine(axes['tactile'], vision_axis):+.3f}")
    parts.append(f"the gap along the vision axis {along:+.2f} of its length")
    return "; ".join(parts)


def corner_edge_axis(x: F32, labels: npt.NDArray[np.str_]) -> F32:
    """The difference of the corner points' mean and the edge points' mean."""
    axis: F32 = x[labels == "corner"].mean(0) - x[labels == "edge"].mean(0)
    return axis


def _cosine(a: F32, b: F32) -> float:
    return float(a @ b) / max(float(np.linalg.norm(a) * np.linalg.norm(b)), 1e-12)


def pairings(
    perception: Perception, seed: int, centred: bool = False
) -> tuple[dict[str, dict[str, float]], str]:
    def embeddings(scene: int, per_class: int, salt: int) -> tuple[F32, F32, list[str]]:
        columns, labels = point_features(
            perception, scene, dict.fromkeys(CLASSES, per_class), salt, PAIRING_STREAM
        )
        return columns["tactile embedding"], columns["vision embedding"], labels

    canon_t, canon_v, canon_l = embeddings(seed + TEST_SCENES, PAIRING_CANONICAL, CANONICAL_SALT)
    tests = [embeddings(seed + i, PAIRING_QUERIES, QUERY_SALT) for i in range(TEST_SCENES)]
    query_t = np.concatenate([t for t, _, _ in tests])
    query_v = np.concatenate([v for _, v, _ in tests])
    query_l = [label for _, _, labels in tests for label in labels]
    gap = gap_line(canon_t, canon_v, canon_l)
    if centred:
        mean_t, mean_v = canon_t.mean(0), canon_v.mean(0)
        canon_t, query_t = unit_rows(canon_t - mean_t), unit_rows(query_t - mean_t)
        canon_v, query_v = unit_rows(canon_v - mean_v), unit_rows(query_v - mean_v)
    out = {}
    for q_name, q in (("tactile", query_t), ("vision", query_v)):
        for c_name, c in (("tactile", canon_t), ("vision", canon_v)):
            out[f"{q_name} -> {c_name}"] = knn_accuracy(q, query_l, c, canon_l)
    return out, gap


class Recentred(torch.nn.Module):
    """An encoder whose unit embeddings lose a fixed vector and are normalised again."""

    def __init__(self, net: torch.nn.Module, centre: F32) -> None:
        super().__init__()
        self.net = net
        self.register_buffer("centre", torch.from_numpy(np.asarray(centre, np.float32)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.normalize(self.net(x) - self.centre, dim=-1)


def training_means(perception: Perception, data: Path, pairs: int) -> tuple[F32, F32]:
    """Each encoder's mean embedding over ``pairs`` training pairs of the checkpoint's dataset."""
    views = checkpoint_pairs(perception, data, "train", pairs, tool="classify_spread")
    sums = {"vision": np.zeros(perception.embed_dim), "tactile": np.zeros(perception.embed_dim)}
    with torch.inference_mode():
        for start in range(0, len(views), 128):
            items = [views[i] for i in range(start, min(start + 128, len(views)))]
            for modality in sums:
                net = getattr(perception.checkpoint, modality)
                sums[modality] += net(torch.stack([i[modality] for i in items])).sum(0).numpy()
    n = len(views)
    return (sums["vision"] / n).astype(np.float32), (sums["tactile"] / n).astype(np.float32)


def recentred(perception: Perception, data: Path, pairs: int, how: str) -> Perception:
    """The checkpoint with its training data's modality gap taken out (``how``: module doc)."""
    mean_v, mean_t = training_means(perception, data, pairs)
    print(
        f"training-pair means over {pairs}: |vision| {np.linalg.norm(mean_v):.3f}, |tactile| "
        f"{np.linalg.norm(mean_t):.3f}, gap {np.linalg.norm(mean_t - mean_v):.3f}; {how}",
        flush=True,
    )
    centre_v, centre_t = (mean_v, mean_t) if how == "centre" else (0 * mean_v, mean_t - mean_v)
    checkpoint = perception.checkpoint
    # duck-typed as the encoders (images in, unit rows out); not an Encoder, so
    # tasks.vision_batch runs it as it is, without its folded copy
    return Perception(
        dataclasses.replace(
            checkpoint,
            vision=Recentred(checkpoint.vision, centre_v),  # type: ignore[arg-type]
            tactile=Recentred(checkpoint.tactile, centre_t),  # type: ignore[arg-type]
        )
    )


def probe_features(perception: Perception, seed: int) -> tuple[dict[str, F32], F32]:
    """:func:`point_features` of corner and edge points on one towels scene; labels 1 for a
    corner."""
    counts = {"corner": PROBE_PER_CLASS, "edge": PROBE_PER_CLASS}
    columns, labels = point_features(perception, seed, counts, QUERY_SALT, PROBE_STREAM)
    return columns, np.asarray([label == "corner" for label in labels], np.float32)


def logistic_accuracy(train: F32, train_y: F32, test: F32, test_y: F32) -> tuple[float, float]:
    """Held-out and training accuracy (%) of an L2-regularised logistic regression fitted by
    gradient descent on standardised features."""
    mean, std = train.mean(0), train.std(0) + 1e-6
    x, xt = (train - mean) / std, (test - mean) / std
    w, b = np.zeros(x.shape[1]), 0.0
    for _ in range(PROBE_STEPS):
        z = 1.0 / (1.0 + np.exp(-(x @ w + b)))
        w -= 0.1 * (x.T @ (z - train_y) / len(train_y) + PROBE_L2 * w)
        b -= 0.1 * float((z - train_y).mean())
    held = float(((xt @ w + b > 0) == (test_y > 0.5)).mean())
    fit = float(((x @ w + b > 0) == (train_y > 0.5)).mean())
    return 100.0 * held, 100.0 * fit


def probe(perception: Perception) -> dict[str, tuple[float, float]]:
    fit = [probe_features(perception, passive_seed(0) + i) for i in range(TEST_SCENES + 1)]
    held = [probe_features(perception, passive_seed(1) + i) for i in range(TEST_SCENES)]
    fit_y, held_y = np.concatenate([y for _, y in fit]), np.concatenate([y for _, y in held])
    out = {}
    for name in PROBE_COLUMNS:
        out[name] = logistic_accuracy(
            np.concatenate([f[name] for f, _ in fit]),
            fit_y,
            np.concatenate([f[name] for f, _ in held]),
            held_y,
        )
    return out


@dataclasses.dataclass(frozen=True)
class TowelPresses:
    """Corner and edge presses on towels scenes: both embeddings, and what each point lies on."""

    tactile: F32
    vision: F32
    labels: npt.NDArray[np.str_]
    scene: npt.NDArray[np.int64]
    towel: npt.NDArray[np.int64]  # unique over the scenes
    properties: dict[str, F32]  # albedo, weave period, facing the light: a value a point


def facing_light(towel: Towel, x: float, y: float) -> float:
    """The cosine between the outward normal of the towel side nearest (x, y) and the room
    light's azimuth: +1 a side lit full on, -1 one facing away. A corner point lies on the
    diagonal, so its side is a tie broken by rounding: read the figure on edges only."""
    # float64, not surface.to_local's float32, which breaks the corners' ties otherwise
    c, s = math.cos(towel.yaw), math.sin(towel.yaw)
    u = c * (x - towel.x0) + s * (y - towel.y0)
    v = -s * (x - towel.x0) + c * (y - towel.y0)
    if towel.half_u - abs(u) < towel.half_v - abs(v):
        normal = towel.yaw + (0.0 if u > 0 else math.pi)
    else:
        normal = towel.yaw + (math.pi / 2 if v > 0 else -math.pi / 2)
    return math.cos(normal - LIGHT_AZIMUTH)


def towel_presses(perception: Perception, scenes: list[int]) -> TowelPresses:
    """``TOWEL_PER_CLASS`` corner and edge points a scene, pressed and seen (``features_at``)."""
    columns: list[dict[str, F32]] = []
    pressed: list[tuple[LabelledPoint, Towel, int]] = []
    for scene in scenes:
        rig = make_scene_rig("towels", scene)
        world = rig.capabilities.extras.get("sim_world")
        assert isinstance(world, SimWorld)
        towels = {o.id: o for o in world.surface.objects if isinstance(o, Towel)}
        counts = dict.fromkeys(TOWEL_CLASSES, TOWEL_PER_CLASS)
        points = labelled_points(rig, counts, scene, QUERY_SALT)
        rng = np.random.default_rng([QUERY_SALT, scene, TOWEL_STREAM])
        columns.append(features_at(perception, rig, points, rng))
        pressed.extend((p, towels[p.towel_id], scene) for p in points)
    properties = {
        "albedo": [towel.albedo for _, towel, _ in pressed],
        "weave period": [towel.period for _, towel, _ in pressed],
        "facing the light": [facing_light(towel, p.x, p.y) for p, towel, _ in pressed],
    }
    return TowelPresses(
        tactile=np.concatenate([c["tactile embedding"] for c in columns]),
        vision=np.concatenate([c["vision embedding"] for c in columns]),
        labels=np.asarray([p.label for p, _, _ in pressed]),
        scene=np.asarray([scene for _, _, scene in pressed], np.int64),
        towel=np.asarray([scene * 1000 + p.towel_id for p, _, scene in pressed], np.int64),
        properties={k: np.asarray(v, np.float32) for k, v in properties.items()},
    )


def between_share(values: F32, groups: npt.NDArray[np.int64]) -> tuple[float, float]:
    """The share of ``values``' variance between the groups' means, and what groups of these
    sizes would take of pure noise, (g - 1) / (n - 1)."""
    keys, inverse = np.unique(groups, return_inverse=True)
    means = np.bincount(inverse, values) / np.bincount(inverse)
    share = float(((means[inverse] - values.mean()) ** 2).mean() / max(values.var(), 1e-12))
    return share, (len(keys) - 1) / max(len(values) - 1, 1)


def towel_report(presses: TowelPresses) -> list[str]:
    """How far apart each modality lays corner and edge against each class's own scatter, and
    what of the tactile-minus-camera offset along the camera's axis a scene, a towel or a
    towel's properties account for."""
    labels = presses.labels
    lines = [f"towels: {len(set(presses.scene))} scenes, {len(labels)} corner and edge presses"]
    axes = {}
    for name, x in (("camera", presses.vision), ("tactile", presses.tactile)):
        axis = axes[name] = corner_edge_axis(x, labels)
        along = (x @ axis) / float(axis @ axis)
        sd = math.sqrt(statistics.fmean(float(along[labels == c].var()) for c in TOWEL_CLASSES))
        lines.append(
            f"  {name}: corner-minus-edge axis {np.linalg.norm(axis):.3f} long; each class's sd "
            f"along it {sd:.2f} of its length (d' {1 / max(sd, 1e-12):.2f})"
        )
    axis = axes["camera"]
    offset = ((presses.tactile - presses.vision) @ axis) / float(axis @ axis)
    for c in TOWEL_CLASSES:
        m = labels == c
        shares = {
            key: between_share(offset[m], groups[m])
            for key, groups in (("scenes", presses.scene), ("towels", presses.towel))
        }
        corr = {
            key: float(np.corrcoef(values[m], offset[m])[0, 1])
            for key, values in presses.properties.items()
        }
        lines.append(
            f"  {c}: tactile minus camera along the camera's axis {offset[m].mean():+.2f} "
            f"(sd {offset[m].std():.2f}); its variance between "
            + ", ".join(f"{k} {v:.2f} (noise {n:.2f})" for k, (v, n) in shares.items())
            + "; its correlation with "
            + ", ".join(f"{k} {v:+.2f}" for k, v in corr.items())
        )
    return lines


def _cells(row: dict[str, float]) -> str:
    return "  ".join(f"{name} {row[name]:5.1f}" for name in ("overall", *CLASSES))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--registry", type=Path, required=True)
    parser.add_argument("--version", default="latest")
    parser.add_argument("--seeds", type=int, default=5, help="ssvtp eval --seed 0 .. N-1")
    parser.add_argument("--pairings", action="store_true", help="the k-NN of every pairing")
    parser.add_argument(
        "--centred", action="store_true", help="pairings with each modality's mean removed"
    )
    parser.add_argument("--probe", action="store_true", help="corner-vs-edge linear probes")
    parser.add_argument(
        "--towels", action="store_true", help="the offset towel by towel (module doc)"
    )
    parser.add_argument(
        "--train-gap",
        choices=("centre", "shift"),
        help="take out the training pairs' modality gap first (module doc)",
    )
    parser.add_argument("--data", type=Path, help="the checkpoint's data directory (--train-gap)")
    parser.add_argument("--train-pairs", type=int, default=2000)
    args = parser.parse_args(argv)
    if args.seeds < 1:
        parser.error("--seeds must be >= 1")
    if args.centred and not args.pairings:
        parser.error("--centred centres the pairings: give --pairings too")
    if args.train_gap and args.data is None:
        parser.error("--train-gap reads the checkpoint's training pairs: give --data too")
    if args.train_pairs < 1:
        parser.error("--train-pairs must be >= 1")
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        perception = Perception.from_registry(args.registry, args.version, Path(tmp))
        if args.train_gap:
            perception = recentred(perception, args.data, args.train_pairs, args.train_gap)
        rows = []
        for k in range(args.seeds):
            seed = passive_seed(k)
            row = table_iv(perception, seed)
            rows.append(row)
            print(f"--seed {k} (towels {seed}): {_cells(row)}", flush=True)
            if args.pairings:
                results, gap = pairings(perception, seed, centred=args.centred)
                for name, cells in results.items():
                    print(f"    k-NN {name:19s} {_cells(cells)}", flush=True)
                print(f"    {gap}", flush=True)
        if args.probe:
            for name, (held, fit) in probe(perception).items():
                print(
                    f"probe, corner against edge, {name}: {held:.1f} % held out ({fit:.1f} % fit)"
                )
        if args.towels:
            scenes = [
                passive_seed(k) + i for k in range(args.seeds) for i in range(TEST_SCENES + 1)
            ]
            for line in towel_report(towel_presses(perception, scenes)):
                print(line, flush=True)
    for stat, fn in (("mean", statistics.fmean), ("sd", statistics.pstdev)):
        summary = {name: fn([r[name] for r in rows]) for name in rows[0]}
        print(f"{stat:>4s} over {len(rows)} seeds: {_cells(summary)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
