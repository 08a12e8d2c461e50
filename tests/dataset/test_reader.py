"""The reader on real collected shards: summary index, linear fallback, torn tails, CRCs."""

from __future__ import annotations

import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from mcap.reader import make_reader

from dataset.errors import ShardReadError
from dataset.manifest import Manifest
from dataset.reader import _index_linear, data_dir_shards, index_shard, open_shards
from dataset.sources import open_source
from schemas.shards import (
    INPROGRESS_SUFFIX,
    TOPIC_CAMERA_IMAGE,
    TOPIC_TACTILE_BACKGROUND,
    TOPIC_TACTILE_IMAGE,
)
from schemas.wire import decode_raw_image
from tests.dataset.conftest import PAIRS, flip_byte


def official_images(path: Path) -> dict[int, dict[str, np.ndarray]]:
    out: dict[int, dict[str, np.ndarray]] = {}
    with path.open("rb") as f:
        for _, channel, message in make_reader(f).iter_messages(
            topics=[TOPIC_CAMERA_IMAGE, TOPIC_TACTILE_IMAGE]
        ):
            raw = RawImage()
            raw.ParseFromString(message.data)
            out.setdefault(message.sequence, {})[channel.topic] = decode_raw_image(raw).copy()
    return out


def test_reads_every_pair_as_the_official_reader_does(collected: Path) -> None:
    reader = open_shards(data_dir_shards(collected))
    assert len(reader) == PAIRS
    assert reader.rounds() == [0, 1, 2]
    samples = list(reader)
    assert len({s.sample_id for s in samples}) == PAIRS
    first_shard = reader.shards[0].path
    official = official_images(first_shard)
    for sample in samples:
        assert sample.camera.shape == (256, 256) and sample.camera.dtype == np.uint8
        assert sample.tactile.shape == (320, 240, 3)
        assert sample.poses_known and sample.camera_pose is not None
        if sample.shard == first_shard:
            seq = sample.record.shard_sequence
            assert np.array_equal(sample.camera, official[seq][TOPIC_CAMERA_IMAGE])
            assert np.array_equal(sample.tactile, official[seq][TOPIC_TACTILE_IMAGE])
    # random access gives the same as iteration, in any order
    for i in (17, 3, 39, 0):
        assert reader[i].sample_id == samples[i].sample_id
        assert np.array_equal(reader[i].tactile, samples[i].tactile)
        # the record alone (no image decoding) is the one the full read gives
        assert reader.record(i) == samples[i].record == reader.images(i)[2]


def test_summary_index_equals_the_linear_walk(collected: Path) -> None:
    for path in data_dir_shards(collected):
        from_summary = index_shard(path)
        linear = _index_linear(path, 0)
        assert from_summary.finished and linear.finished
        assert from_summary.refs == linear.refs
        assert from_summary.rig == linear.rig and from_summary.round == linear.round


def test_unfinished_shard_with_a_torn_tail_keeps_complete_samples(
    collected: Path, tmp_path: Path
) -> None:
    source = data_dir_shards(collected)[0]
    full = index_shard(source)
    # cut inside the 6th sample's chunk: 5 complete samples stand
    cut = full.refs[5].chunk_offset + full.refs[5].chunk_length // 2
    torn = tmp_path / ("r0000_p000" + INPROGRESS_SUFFIX)
    torn.write_bytes(source.read_bytes()[:cut])
    index = index_shard(torn)
    assert not index.finished and index.tail_error is not None
    assert [r.sample_id for r in index.refs] == [r.sample_id for r in full.refs[:5]]
    reader = open_shards([torn])
    assert [s.sample_id for s in reader] == [r.sample_id for r in full.refs[:5]]
    # a finished name without a footer falls back to the walk too
    named = tmp_path / "r0000_p000.mcap"
    shutil.copy(torn, named)
    assert len(index_shard(named).refs) == 5


def test_flipped_byte_is_caught_with_crcs(collected: Path, tmp_path: Path) -> None:
    copy = tmp_path / "r.mcap"
    shutil.copy(data_dir_shards(collected)[0], copy)
    ref = index_shard(copy).refs[2]
    flip_byte(copy, ref.chunk_offset + ref.chunk_length - 1000)  # inside compressed data
    checked = open_shards([copy], validate_crcs=True)
    with pytest.raises(ShardReadError, match=r"CRC|unreadable|decode"):
        checked.read(checked.refs[2])


def test_reader_pickles_without_open_files(collected: Path) -> None:
    reader = open_shards(data_dir_shards(collected))
    _ = reader[0]
    clone = pickle.loads(pickle.dumps(reader))
    assert clone._fds == {} and np.array_equal(clone[5].camera, reader[5].camera)


def test_open_source_names(collected: Path, version: Manifest) -> None:
    assert len(open_source(collected).reader) == PAIRS  # a data directory
    vid = version.id
    opened = open_source(collected / "datasets" / vid / "manifest.json")
    assert opened.manifest is not None and opened.manifest.id == vid
    assert open_source(vid, data_dir=collected).manifest == opened.manifest


def test_each_shard_gives_its_rounds_recorded_no_contact_frame(collected: Path) -> None:
    reader = open_shards(data_dir_shards(collected))
    official: dict[str, np.ndarray] = {}
    for shard in reader.shards:
        with shard.path.open("rb") as f:
            for _, _, message in make_reader(f).iter_messages(topics=[TOPIC_TACTILE_BACKGROUND]):
                raw = RawImage()
                raw.ParseFromString(message.data)
                official[str(shard.path)] = decode_raw_image(raw).copy()
    assert len(official) == len(reader.shards)
    for i, ref in enumerate(reader.refs):
        frame = reader.background(i)
        assert frame is not None and frame.shape == (320, 240, 3)
        assert np.array_equal(frame, official[str(reader.shards[ref.shard].path)])
        assert np.array_equal(reader.no_contact_frame(i), frame)
    # the linear walk (an unfinished shard) finds the same chunk as the summary
    for path in data_dir_shards(collected):
        assert _index_linear(path, 0).background_chunk == index_shard(path).background_chunk


def test_a_shard_without_a_background_falls_back_to_its_rounds_median_frame(
    collected: Path,
) -> None:
    reader = open_shards(data_dir_shards(collected))
    for shard in reader.shards:
        shard.background_chunk = None  # as an imported shard, which recorded none
    first_round = [i for i, ref in enumerate(reader.refs) if ref.round == 0]
    frame = reader.no_contact_frame(first_round[0])
    assert reader.background(first_round[0]) is None
    frames = np.stack([reader.images(i)[1] for i in first_round])
    assert np.array_equal(frame, np.rint(np.median(frames, axis=0)).astype(np.uint8))
    assert frame is reader.no_contact_frame(first_round[-1])  # once per round
