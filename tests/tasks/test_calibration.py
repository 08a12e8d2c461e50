"""Thresholds from a checkpoint's held-out rounds: real shards from the sim collector, a tiny
checkpoint whose manifest names that dataset version."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from dataset.versions import create_version
from tasks.calibration import calibrate, neighbourhood_scores
from tasks.errors import TaskError
from tasks.perception import Perception
from tests.sim_data import collect_sim_shards
from tests.training.conftest import draft_fields, tiny_networks
from training.registry import Registry


def test_neighbourhood_scores_use_the_nearest_pairs() -> None:
    # an "a" cluster and a "b" cluster far apart, and one odd "b" pair inside the "a" cluster
    xy = np.array([[0, 0], [0.01, 0], [0.02, 0], [1, 0], [1.01, 0], [1.02, 0], [0.015, 0.001]])
    a, b = np.array([1.0, 0.0], np.float32), np.array([0.0, 1.0], np.float32)
    emb = np.stack([a, a, a, b, b, b, b])
    scores = neighbourhood_scores(emb, xy, window=2)
    np.testing.assert_allclose(scores[3:6], 1.0)  # the b cluster: only b neighbours
    assert scores[6] == pytest.approx(0.0)  # the odd pair: its two nearest are "a"
    np.testing.assert_allclose(scores[:3], 0.5)  # each "a": the odd one and another "a"


def test_calibration_reads_the_checkpoints_held_out_rounds(tmp_path: Path) -> None:
    data = collect_sim_shards(tmp_path / "data", 32, per_shard=8)
    manifest, _ = create_version(data, test_rounds=[1])
    fields = replace(draft_fields(), dataset={"version": manifest.id, "shards": []})
    Registry(tmp_path / "reg").publish(tiny_networks(), fields)
    perception = Perception.from_registry(tmp_path / "reg", "latest", tmp_path / "cache")
    calibration = calibrate(perception, data)
    assert calibration.dataset_version == manifest.id
    assert calibration.pairs == 16  # one round of the small grid
    assert calibration.reference_tactile.shape == (16, perception.embed_dim)
    expected = float(np.quantile(calibration.anomaly_scores, 0.05))
    assert calibration.anomaly_threshold == pytest.approx(expected)
    assert -1.0 <= calibration.anomaly_threshold <= 1.0


def test_calibration_refuses_a_checkpoint_of_other_data(tmp_path: Path) -> None:
    data = collect_sim_shards(tmp_path / "data", 32, per_shard=8)
    create_version(data, test_rounds=[1])
    Registry(tmp_path / "reg").publish(tiny_networks(), draft_fields())  # names "ds-test"
    perception = Perception.from_registry(tmp_path / "reg", "latest", tmp_path / "cache")
    with pytest.raises(TaskError, match="ds-test"):
        calibrate(perception, data)
