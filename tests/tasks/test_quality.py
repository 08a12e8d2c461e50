"""The quality protocol by kind of pair, and `ssvtp checkpoints show` on collector-made shards."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from dataset.versions import DatasetStore, create_version
from tasks.quality import PairTruth, label_pairs, retrieval_by_kind, rotation_accuracy_by_truth
from tasks.quality_figures import KIND_COLOURS, embedding_map
from tests.sim_data import collect_sim_shards
from tests.training.conftest import REPO, draft_fields, subprocess_env, tiny_config, tiny_networks
from training.registry import Registry
from training.trainer import model_spec


@pytest.fixture(scope="module")
def published(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three small rounds on the sim rig, round 2 held out, random tiny networks published
    against that version: what `show` needs (figures need no trained network)."""
    root = tmp_path_factory.mktemp("quality")
    data = collect_sim_shards(root / "data", 48, per_shard=8)
    manifest, _ = create_version(data, test_rounds=[2])
    fields = replace(draft_fields(), dataset={"version": manifest.id, "shards": []})
    Registry(data / "checkpoints").publish(tiny_networks(), fields)
    return data


def test_held_out_pairs_get_their_kind_from_the_recorded_scene(published: Path) -> None:
    store = DatasetStore(published)
    manifest = store.latest()
    reader = store.reader(manifest)
    indices = reader.indices_of_rounds(manifest.splits.test)
    truth = label_pairs(reader, indices)
    assert len(truth) == len(indices) == 16
    assert all(t.kind in ("base", "object", "seen", "felt") for t in truth)
    # the same pairs from a reader that lost the rig record: no ground truth, said so
    for shard in reader.shards:
        shard.rig = None
    assert {t.kind for t in label_pairs(reader, indices)} == {"unknown"}


def test_look_alike_groups_never_span_two_rounds(published: Path) -> None:
    """Each round lays out its own base cloth and objects (feature ids restart per surface):
    the base cloth of round 0 is no look-alike of round 1's."""
    store = DatasetStore(published)
    reader = store.reader(store.latest())
    indices = list(range(len(reader.refs)))
    truth = label_pairs(reader, indices)
    alike = [
        (reader.refs[i].round, t.group)
        for i, t in zip(indices, truth, strict=True)
        if t.kind in ("base", "object")
    ]
    assert len({r for r, _ in alike}) >= 2  # look-alikes in more than one round
    assert all(group.startswith(f"round-{r}-") for r, group in alike)


def test_retrieval_by_kind_against_its_ceiling() -> None:
    # 20 look-alikes (one group, identical embeddings in both modalities) and 20 unique pairs
    g = torch.Generator().manual_seed(0)
    embeddings = torch.nn.functional.normalize(torch.randn(21, 8, generator=g), dim=1)
    unique, same = embeddings[1:], embeddings[:1].repeat(20, 1)
    v = t = torch.cat([same, unique])
    truth = [PairTruth("base", "base", False)] * 20 + [
        PairTruth("felt", f"unique-{i}", True) for i in range(20)
    ]
    report = retrieval_by_kind(v, t, truth, candidates=40, draws=1)
    assert report["felt"]["v2t_top1"] == 1.0 and report["felt"]["ceiling_top1"] == 1.0
    # look-alikes tie with each other: ties count against, as the ceiling says they must lose
    assert report["base"]["v2t_top1"] == 0.0
    assert report["base"]["ceiling_top5"] == pytest.approx(5 / 20)
    assert report["all"]["share"] == 1.0 and report["base"]["share"] == pytest.approx(0.5)


def test_rotation_accuracy_on_oriented_pairs_and_modulo_half_a_turn() -> None:
    truth = [PairTruth("felt", str(i), i < 2) for i in range(4)]
    labels = torch.tensor([0, 5, 3, 10])
    predicted = torch.tensor([1, 14, 7, 10])  # right, half a turn off, off, right
    r = rotation_accuracy_by_truth(predicted, labels, truth, bins=18)
    assert r["rotation_within1"] == 0.5 and r["oriented_within1"] == 0.5
    assert r["oriented_within1_mod180"] == 1.0 and r["oriented_pairs"] == 2.0


def test_a_half_turn_network_is_scored_on_the_half_turn_only() -> None:
    truth = [PairTruth("felt", str(i), i < 2) for i in range(4)]
    labels = torch.tensor([0, 5, 3, 8]) % 9  # the half-turn bins of labels 0, 14, 3, 17
    predicted = torch.tensor([1, 5, 7, 0])  # within one, right, off, within one across the fold
    r = rotation_accuracy_by_truth(predicted, labels, truth, bins=18, period_deg=180)
    assert r["rotation_within1_mod180"] == 0.75 and r["oriented_within1_mod180"] == 1.0
    assert "rotation_within1" not in r and "oriented_within1" not in r


def test_the_embedding_map_s_legend_lists_the_kinds_it_shows() -> None:
    truth = [PairTruth("base", "base", False)] * 4 + [
        PairTruth("felt", f"unique-{i}", True) for i in range(4)
    ]
    vision = torch.nn.functional.normalize(
        torch.randn(8, 16, generator=torch.Generator().manual_seed(0)), dim=-1
    )
    canvas = embedding_map(vision, vision.flip(0), truth, [0] * 8)
    # the legend's dots: one row of 24 px each, at x = 740 beside the 720 px map
    dots = [tuple(int(c) for c in canvas[30 + 24 * k, 740]) for k in range(len(KIND_COLOURS))]
    assert dots[:2] == [KIND_COLOURS["base"], KIND_COLOURS["felt"]]
    assert dots[2:] == [(255, 255, 255)] * (len(KIND_COLOURS) - 2)


def _nontrivial_png(path: Path) -> np.ndarray:
    image = cv2.imread(str(path))
    assert image is not None and image.shape[0] >= 96 and image.shape[1] >= 96
    colours, counts = np.unique(image.reshape(-1, 3), axis=0, return_counts=True)
    assert len(colours) > 8  # drawn content, not a blank sheet
    assert counts.sum() - counts.max() > 1000  # pixels off the background
    return image


def test_checkpoints_show_writes_the_figures_and_the_report(
    published: Path, tmp_path: Path
) -> None:
    out = tmp_path / "show"
    cmd = [
        sys.executable, "-m", "ssvtp.cli", "checkpoints", "show", "latest",
        "--data", str(published), "--out", str(out),
    ]  # fmt: skip
    proc = subprocess.run(
        cmd, capture_output=True, text=True, timeout=300, cwd=REPO, env=subprocess_env()
    )
    assert proc.returncode == 0, proc.stderr
    assert "held-out pairs" in proc.stdout and "rotation within one bin" in proc.stdout
    retrieval = _nontrivial_png(out / "retrieval.png")
    assert retrieval.shape[1] >= 6 * 96  # the query and its five
    _nontrivial_png(out / "embedding_map.png")
    _nontrivial_png(out / "rotation.png")
    report = json.loads((out / "quality.json").read_text())
    assert (report["pairs"] == 16 and "felt" in report["retrieval"]) or "base" in report[
        "retrieval"
    ]
    assert 0.0 <= report["rotation"]["rotation_within1"] <= 1.0


def test_a_half_turn_network_is_shown_on_the_half_turn(published: Path, tmp_path: Path) -> None:
    # the same networks, declared trained modulo 180 degrees, in a registry of their own
    dataset = json.loads((published / "checkpoints" / "v0001" / "manifest.json").read_text())
    spec = model_spec(tiny_config(rotation={"period_deg": 180}), with_rotation=True)
    fields = replace(draft_fields(), dataset=dataset["dataset"], model=spec.model_dump())
    Registry(tmp_path / "registry").publish(tiny_networks(), fields)
    cmd = [
        sys.executable, "-m", "ssvtp.cli", "checkpoints", "show", "latest", "--data",
        str(published), "--registry", str(tmp_path / "registry"), "--out", str(tmp_path / "show"),
    ]  # fmt: skip
    proc = subprocess.run(
        cmd, capture_output=True, text=True, timeout=300, cwd=REPO, env=subprocess_env()
    )
    assert proc.returncode == 0, proc.stderr
    assert "rotation within one bin modulo 180 degrees" in proc.stdout
    rotation = json.loads((tmp_path / "show" / "quality.json").read_text())["rotation"]
    assert 0.0 <= rotation["rotation_within1_mod180"] <= 1.0 and "rotation_within1" not in rotation
    _nontrivial_png(tmp_path / "show" / "rotation.png")


def test_checkpoints_show_without_its_dataset_is_one_line(tmp_path: Path) -> None:
    Registry(tmp_path / "data" / "checkpoints").publish(tiny_networks(), draft_fields())
    cmd = [sys.executable, "-m", "ssvtp.cli", "checkpoints", "show", "latest",
           "--data", str(tmp_path / "data"), "--out", str(tmp_path / "show")]  # fmt: skip
    proc = subprocess.run(
        cmd, capture_output=True, text=True, timeout=300, cwd=REPO, env=subprocess_env()
    )
    assert proc.returncode != 0
    assert "Traceback" not in proc.stderr and "ds-test" in proc.stderr
