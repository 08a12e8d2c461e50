"""Versions: content ids, atomic manifests, splits by round, statistics, verify."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from dataset.errors import IntegrityError
from dataset.manifest import Manifest, version_id
from dataset.splits import split_rounds
from dataset.versions import DatasetStore, create_version, verify_shard, verify_version
from tests.dataset.conftest import PAIRS, flip_byte


def test_version_id_is_the_content_hash_and_creation_is_idempotent(
    data_copy: Path, version: Manifest
) -> None:
    assert version.id == version_id(version.model_dump(mode="json"))
    again, created = create_version(data_copy, test_rounds=[2])
    assert not created and again.id == version.id
    other, created = create_version(data_copy, test_rounds=[1])
    assert created and other.id != version.id  # other splits, other content, other id
    assert sorted(DatasetStore(data_copy).ids()) == sorted([version.id, other.id])
    assert not list((data_copy / "datasets").rglob("*.tmp"))


def test_manifest_contents(version: Manifest) -> None:
    assert version.samples == PAIRS and len(version.shards) == 5
    assert all(len(s.sha256) == 64 and s.bytes > 0 for s in version.shards)
    assert version.splits.test == [2] and version.splits.train == [0, 1]
    stats = version.statistics
    assert stats.samples == PAIRS
    assert stats.test_samples == sum(r.samples for r in stats.rounds if r.round == 2) == 8
    assert [r.samples for r in stats.rounds] == [16, 16, 8]
    assert stats.camera is not None and 0.05 < stats.camera.mean[0] < 0.95
    assert stats.tactile is not None and len(stats.tactile.std) == 3
    assert stats.force_n is not None and 15 < stats.force_n.mean < 25
    assert sum(stats.force_n.histogram_counts) == PAIRS
    assert stats.imported_samples == 0


def test_splits_hold_out_whole_rounds_and_are_stable_as_data_grows() -> None:
    small = split_rounds(range(20), test_fraction=0.2, seed=1)
    grown = split_rounds(range(60), test_fraction=0.2, seed=1)
    assert not set(small.train) & set(small.test)
    assert set(small.test) == set(grown.test) & set(range(20))
    assert split_rounds([0, 1, 2], test_fraction=0.1).test  # at least one round held out
    with pytest.raises(ValueError, match="not in the data"):
        split_rounds([0, 1], test_rounds=[5])


def test_a_tampered_manifest_is_refused(data_copy: Path, version: Manifest) -> None:
    path = data_copy / "datasets" / version.id / "manifest.json"
    document = json.loads(path.read_text())
    document["shards"][0]["sha256"] = "0" * 64
    path.write_text(json.dumps(document))
    with pytest.raises(IntegrityError, match="does not match its content"):
        DatasetStore(data_copy).load(version.id)


def test_verify_passes_and_catches_a_flipped_byte(data_copy: Path, version: Manifest) -> None:
    store = DatasetStore(data_copy)
    report = verify_version(store, version)
    assert report.ok and report.samples == PAIRS
    target = data_copy / version.shards[1].path
    flip_byte(target, target.stat().st_size // 2)
    report = verify_version(store, version)
    assert not report.ok
    bad = next(s for s in report.shards if not s.ok)
    assert bad.path == version.shards[1].path
    assert any("sha256" in p for p in bad.problems)
    assert any("CRC" in p or "unreadable" in p for p in bad.problems)
    # without a manifest the CRCs alone still catch it
    assert not verify_shard(target).ok


def test_reader_of_a_version_refuses_a_changed_file(data_copy: Path, version: Manifest) -> None:
    with (data_copy / version.shards[0].path).open("ab") as f:
        f.write(b"x")
    with pytest.raises(IntegrityError, match="bytes"):
        DatasetStore(data_copy).reader(version)


def test_a_shard_counts_once_and_sample_ids_are_unique_within_a_folder(data_copy: Path) -> None:
    shards = sorted((data_copy / "shards").glob("*.mcap"))
    twin = data_copy / "imports" / "copy" / shards[0].name
    twin.parent.mkdir(parents=True)
    shutil.copy(shards[0], twin)  # the same file in another folder: still one shard
    with pytest.raises(IntegrityError, match="is the same file as shards/"):
        create_version(data_copy, [*shards, twin])
    renamed = shards[0].with_name("r0099_p000.mcap")
    shutil.copy(shards[0], renamed)  # the same samples twice in one rig's folder
    with pytest.raises(IntegrityError, match="is in both"):
        create_version(data_copy, [*shards, renamed])
