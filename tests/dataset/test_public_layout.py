"""Public SSVTP/TVL layout: round trips, hand-made public folders, swapped folders, bad input."""

from __future__ import annotations

import filecmp
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from dataset.errors import LayoutError
from dataset.manifest import Manifest
from dataset.public_layout import ImportOptions, export_public, import_public
from dataset.reader import data_dir_shards
from dataset.versions import DatasetStore
from tests.public_data import public_folder


def _compare_trees(a: Path, b: Path) -> None:
    for name in ("train.csv", "test.csv"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    for folder in ("images_rgb", "images_tac"):
        names = sorted(p.name for p in (a / folder).iterdir())
        assert names == sorted(p.name for p in (b / folder).iterdir())
        _same, mismatch, errors = filecmp.cmpfiles(a / folder, b / folder, names, shallow=False)
        assert not mismatch and not errors, mismatch[:3]


def test_export_import_export_is_identical(
    collected: Path, version: Manifest, tmp_path: Path
) -> None:
    store = DatasetStore(collected)
    first = export_public(store.reader(version), version, tmp_path / "export1")
    assert (first.train, first.test) == (32, 8)
    header = (tmp_path / "export1" / "train.csv").read_text().splitlines()[0]
    assert header == "url,tactile,caption"
    assert (tmp_path / "export1" / "test.csv").read_text().splitlines()[0] == "url,caption"

    report = import_public(tmp_path / "export1", tmp_path / "data")
    assert report.pairs == 40 and report.camera_crop == 1.0 and not report.swapped
    imported = DatasetStore(tmp_path / "data").load(report.version)
    assert imported.source == "imported" and imported.statistics.imported_samples == 40
    assert imported.statistics.force_n is None  # no forces: not made up
    reader = DatasetStore(tmp_path / "data").reader(imported)
    sample = reader[0]
    assert not sample.poses_known and sample.camera_pose is None and sample.record.origin
    assert not list((tmp_path / "data").glob("shards/*"))  # never where the collector resumes

    export_public(reader, imported, tmp_path / "export2")
    _compare_trees(tmp_path / "export1", tmp_path / "export2")
    # the pixels survive too, up to the first JPEG encoding
    original = DatasetStore(collected).reader(version)
    order = [i for i, r in enumerate(original.refs) if r.round != 2]
    cam0 = original[order[0]].camera.astype(int)
    assert np.abs(cam0 - sample.camera.astype(int)).mean() < 2.0


def test_imported_shards_declare_the_collector_channels(collected: Path, tmp_path: Path) -> None:
    folder = public_folder(tmp_path / "pub", n_train=2, n_test=0)
    report = import_public(folder, tmp_path / "data")

    def layout(path: Path) -> dict[str, tuple[str, str, str]]:
        with path.open("rb") as f:
            summary = make_reader(f).get_summary()
        assert summary is not None
        return {
            c.topic: (
                c.message_encoding,
                summary.schemas[c.schema_id].name,
                summary.schemas[c.schema_id].encoding,
            )
            for c in summary.channels.values()
        }

    imported = sorted(Path(report.imported_to).glob("*.mcap"))[0]
    assert layout(imported) == layout(data_dir_shards(collected)[0])


def test_hand_made_public_folder_with_rgb_and_tac_in_its_path(tmp_path: Path) -> None:
    folder = public_folder(tmp_path / "rgb_data" / "tac_rgb_set", swap={1})
    report = import_public(folder, tmp_path / "data")
    assert (report.pairs, report.train, report.test) == (6, 4, 2)
    assert report.swapped == ["images_rgb/image_1_rgb.jpg <-> images_tac/image_1_tac.jpg"]
    assert report.camera_crop == pytest.approx(0.30) and report.paired_by == "csv"
    store = DatasetStore(tmp_path / "data")
    manifest = store.load(report.version)
    reader = store.reader(manifest)
    assert manifest.splits.test and manifest.statistics.test_samples == 2
    captions = [reader[i].record.caption for i in range(len(reader))]
    assert captions == ["cloth 0", "cloth 1", "cloth 2", "cloth 3", "seam 4", "seam 5"]
    for i in range(len(reader)):
        sample = reader[i]
        assert sample.camera.shape == (256, 256) and sample.tactile.shape == (320, 240, 3)
        # the swapped pair came back the right way round: tactile is red, camera has the disc
        assert sample.tactile[..., 0].mean() > 150 > sample.tactile[..., 1].mean()
        assert sample.camera[128, 128] > sample.camera[2, 2] + 50
        assert sample.record.source == "imported" and not sample.record.poses_known


def test_tactile_colour_order_flag(tmp_path: Path) -> None:
    folder = public_folder(tmp_path / "pub", n_train=1, n_test=0)
    as_rgb = import_public(folder, tmp_path / "a")
    as_bgr = import_public(folder, tmp_path / "b", ImportOptions(tactile_order="bgr"))
    red = DatasetStore(tmp_path / "a").reader(DatasetStore(tmp_path / "a").load(as_rgb.version))
    blue = DatasetStore(tmp_path / "b").reader(DatasetStore(tmp_path / "b").load(as_bgr.version))
    assert red[0].tactile[..., 0].mean() > 150 and blue[0].tactile[..., 2].mean() > 150
    assert "rgb" in as_rgb.tactile_order_note.lower()


def test_missing_and_unpaired_files_are_clear_errors(tmp_path: Path) -> None:
    folder = public_folder(tmp_path / "pub")
    (folder / "images_tac" / "image_2_tac.jpg").unlink()
    with pytest.raises(LayoutError, match=r"missing.*image_2_tac\.jpg"):
        import_public(folder, tmp_path / "data")
    report = import_public(folder, tmp_path / "data", ImportOptions(allow_unpaired=True))
    assert report.pairs == 5 and len(report.skipped) == 1

    (folder / "train.csv").unlink()
    with pytest.raises(LayoutError, match=r"no train\.csv.*--pair-by-index"):
        import_public(folder, tmp_path / "data2")
    with pytest.raises(LayoutError, match="no partner"):
        import_public(folder, tmp_path / "data2", ImportOptions(pair_by_index=True))
    by_index = import_public(
        folder, tmp_path / "data2", ImportOptions(pair_by_index=True, allow_unpaired=True)
    )
    assert by_index.pairs == 5 and by_index.paired_by.startswith("index")

    (folder / "images_tac").rename(folder / "tactile")
    with pytest.raises(LayoutError, match="no images_tac folder"):
        import_public(folder, tmp_path / "data3")
