"""Shards written by the collector, read back with the official mcap readers."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from collector.progress import load_index
from collector.shards import repair_unfinished
from schemas.geometry import Pose
from schemas.shard_scan import scan_shard
from schemas.shard_writer import ShardWriter
from schemas.shards import (
    INPROGRESS_SUFFIX,
    METADATA_CONTENTS,
    METADATA_RIG,
    METADATA_ROUND,
    QUARANTINE_DIR,
    SAMPLE_TOPICS,
    TOPIC_CAMERA_IMAGE,
    TOPIC_CAMERA_POSE,
    TOPIC_SAMPLE,
    TOPIC_TACTILE_IMAGE,
    TOPIC_TACTILE_POSE,
    QualityFlags,
    RigMetadata,
    RoundMetadata,
    SampleRecord,
    SkipRecord,
)
from schemas.wire import decode_raw_image, pose_in_frame, raw_image

RIG = RigMetadata(
    software_version="test",
    rig="sim/sim/sim",
    clock="sim",
    mount_offset_m=(0.0, -0.06, 0.0),
    stamp_force_n=20.0,
    grid_spacing_m=0.02,
    grid_jitter_m=0.01,
    grid_yaw_max_rad=0.785,
    camera_shape=(256, 256),
)


def round_meta(index: int = 0) -> RoundMetadata:
    return RoundMetadata(
        round=index,
        seed=1,
        surface="towel and shirt",
        grid_points=10,
        started_unix=0.0,
        region=(0, 0.5, 0, 0.5),
    )


def make_sample(
    seq: int, grid_index: int, rng: np.random.Generator
) -> tuple[SampleRecord, dict[str, Any]]:
    camera = rng.integers(0, 255, (256, 256), dtype=np.uint8)
    tactile = rng.integers(0, 255, (320, 240, 3), dtype=np.uint8)
    pose = Pose(x=0.1 + grid_index * 0.02, y=0.2, z=0.01, yaw=0.3)
    record = SampleRecord(
        sample_id=f"0000-{grid_index:04d}",
        round=0,
        shard_sequence=seq,
        grid_index=grid_index,
        grid_row=0,
        grid_col=grid_index,
        surface="towel and shirt",
        planned=pose,
        jitter_xy_m=(0.001, -0.002),
        jitter_yaw_rad=0.3,
        camera_pose=pose,
        tactile_pose=pose,
        contact_force_n=20.1,
        camera_timestamp_ns=1000 + seq,
        tactile_timestamp_ns=2000 + seq,
        camera_mm_per_px=0.125,
        tactile_mm_per_px=0.05,
        camera_serial="cam",
        tactile_serial="D1",
        quality=QualityFlags(force_ok=True, aligned=True, fresh_frames=True, attempts=1),
    )
    payloads = {
        TOPIC_CAMERA_IMAGE: raw_image(camera, 1000 + seq, "camera").SerializeToString(),
        TOPIC_CAMERA_POSE: pose_in_frame(pose, 1000 + seq, "workspace").SerializeToString(),
        TOPIC_TACTILE_IMAGE: raw_image(tactile, 2000 + seq, "tactile").SerializeToString(),
        TOPIC_TACTILE_POSE: pose_in_frame(pose, 2000 + seq, "workspace").SerializeToString(),
    }
    return record, {"payloads": payloads, "camera": camera, "tactile": tactile}


def write_shard(
    path: Path, n: int, finish: bool = True
) -> tuple[ShardWriter, list[int], list[Any]]:
    rng = np.random.default_rng(0)
    writer = ShardWriter(path)
    writer.start(RIG, round_meta())
    background = rng.integers(0, 255, (320, 240, 3), dtype=np.uint8)
    writer.write_background(raw_image(background, 5, "tactile").SerializeToString(), 5)
    ends, samples = [], []
    for i in range(n):
        record, extra = make_sample(i, i, rng)
        writer.write_sample(record, extra["payloads"])
        ends.append(writer.bytes_written)
        samples.append((record, extra))
    if finish:
        writer.finish()
    else:
        writer.abandon()
    return writer, ends, samples


def test_finished_shard_reads_with_official_reader(tmp_path: Path) -> None:
    path = tmp_path / "r0000_p000.mcap"
    _, _, samples = write_shard(path, 3)
    assert path.exists() and not list(tmp_path.glob(f"*{INPROGRESS_SUFFIX}"))
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None
        schemas = {s.name: s.encoding for s in summary.schemas.values()}
        assert schemas["foxglove.RawImage"] == "protobuf"
        assert schemas["foxglove.PoseInFrame"] == "protobuf"
        assert schemas["ssvtp.SampleRecord"] == "jsonschema"
        channels = {c.topic: c.message_encoding for c in summary.channels.values()}
        assert channels[TOPIC_SAMPLE] == "json" and channels[TOPIC_CAMERA_IMAGE] == "protobuf"
        assert summary.statistics is not None
        counts = {
            summary.channels[k].topic: v
            for k, v in summary.statistics.channel_message_counts.items()
        }
        for topic in (*SAMPLE_TOPICS, TOPIC_SAMPLE):
            assert counts[topic] == 3
        names = {m.name for m in reader.iter_metadata()}
        assert {METADATA_RIG, METADATA_ROUND, METADATA_CONTENTS} <= names
        cameras = [
            decode_raw_image(msg)
            for _, _, _, msg in reader.iter_decoded_messages(topics=[TOPIC_CAMERA_IMAGE])
        ]
    assert all(np.array_equal(c, s[1]["camera"]) for c, s in zip(cameras, samples, strict=True))
    # chunks are zstd-compressed
    assert all(ci.compression == "zstd" for ci in summary.chunk_indexes)


def test_killed_shard_is_repaired_with_every_acknowledged_sample(tmp_path: Path) -> None:
    path = tmp_path / "r0000_p000.mcap"
    writer, _, samples = write_shard(path, 4, finish=False)
    partial = writer.path
    assert partial.name.endswith(INPROGRESS_SUFFIX)
    # the plain indexed reader cannot use the unfinished file
    with partial.open("rb") as f, pytest.raises(Exception):  # noqa: B017
        list(make_reader(f).iter_messages())
    (repaired,) = repair_unfinished(tmp_path)
    assert (repaired.final, repaired.kept, repaired.damage) == (path, 4, ())
    assert not partial.exists()
    scan = scan_shard(path, validate_crcs=True)
    assert scan.finished
    assert [s.record.sample_id for s in scan.samples] == [s[0].sample_id for s in samples]
    tactile = RawImage()
    tactile.ParseFromString(scan.samples[2].payloads[TOPIC_TACTILE_IMAGE])
    assert np.array_equal(decode_raw_image(tactile), samples[2][1]["tactile"])
    assert scan.background is not None
    index = load_index(tmp_path)
    assert index.acknowledged == 4 and index.rounds[0].done == {0, 1, 2, 3}


@pytest.mark.parametrize("cut_seed", range(6))
def test_torn_tail_loses_at_most_the_sample_in_flight(tmp_path: Path, cut_seed: int) -> None:
    path = tmp_path / "r0000_p000.mcap"
    writer, ends, _ = write_shard(path, 5, finish=False)
    data = writer.path.read_bytes()
    rng = np.random.default_rng(cut_seed)
    cut = int(rng.integers(ends[0] - 100, len(data)))
    writer.path.write_bytes(data[:cut])
    committed = sum(1 for end in ends if end <= cut)
    repair_unfinished(tmp_path)
    scan = scan_shard(path)
    assert len(scan.samples) == committed


def test_repair_twin_left_by_a_crash_is_removed(tmp_path: Path) -> None:
    path = tmp_path / "r0000_p000.mcap"
    write_shard(path, 2)
    (tmp_path / f"r0000_p000{INPROGRESS_SUFFIX}").write_bytes(b"\x89MCAP0\r\n")
    repair_unfinished(tmp_path)
    assert not list(tmp_path.glob(f"*{INPROGRESS_SUFFIX}"))
    assert load_index(tmp_path).acknowledged == 2


def test_skip_records_count_as_visited(tmp_path: Path) -> None:
    writer = ShardWriter(tmp_path / "r0000_p000.mcap")
    writer.start(RIG, round_meta())
    writer.write_skip(SkipRecord(round=0, grid_index=3, reason="force", timestamp_ns=1))
    writer.abandon()
    repair_unfinished(tmp_path)
    state = load_index(tmp_path).rounds[0]
    assert state.skipped == {3} and state.done == set()


def test_flipped_byte_is_caught_by_crc_validation(tmp_path: Path) -> None:
    path = tmp_path / "r0000_p000.mcap"
    _, ends, _ = write_shard(path, 2)
    data = bytearray(path.read_bytes())
    data[ends[0] - 2000] ^= 0xFF  # inside the first sample's chunk
    path.write_bytes(bytes(data))
    with pytest.raises(Exception, match=r"(?i)crc"):
        scan_shard(path, validate_crcs=True)


# --- damaged shards: quarantined, never deleted; what still reads is recovered ---------------


def rebuilt(path: Path, round_index: int, samples: object) -> tuple[RigMetadata, RoundMetadata]:
    return RIG, round_meta(round_index)


def test_a_damaged_start_is_quarantined_and_its_samples_recovered(tmp_path: Path) -> None:
    path = tmp_path / "r0000_p000.mcap"
    writer, _, samples = write_shard(path, 8, finish=False)
    damaged = bytearray(writer.path.read_bytes())
    damaged[:4096] = bytes(4096)  # header, rig and round records and the first chunk's start
    writer.path.write_bytes(bytes(damaged))
    (repair,) = repair_unfinished(tmp_path, rebuilt)
    assert repair.kept == 8 and repair.damage
    assert repair.quarantined is not None and repair.quarantined.read_bytes() == bytes(damaged)
    assert repair.quarantined.parent == tmp_path / QUARANTINE_DIR
    scan = scan_shard(path, validate_crcs=True)
    assert scan.finished
    assert [s.record.sample_id for s in scan.samples] == [s[0].sample_id for s in samples]
    assert not list(tmp_path.glob(f"*{INPROGRESS_SUFFIX}"))


def test_without_its_records_a_damaged_shard_is_moved_aside_not_deleted(tmp_path: Path) -> None:
    writer, _, _ = write_shard(tmp_path / "r0000_p000.mcap", 3, finish=False)
    damaged = b"\0" * 4096 + writer.path.read_bytes()[4096:]
    writer.path.write_bytes(damaged)
    (repair,) = repair_unfinished(tmp_path)  # no fallback for the lost rig and round records
    assert repair.final is None and repair.quarantined is not None
    assert repair.quarantined.read_bytes() == damaged
    assert "records are lost" in repair.describe()


def test_repair_drops_a_chunk_that_fails_its_crc_and_says_so(tmp_path: Path) -> None:
    path = tmp_path / "r0000_p000.mcap"
    writer, ends, samples = write_shard(path, 8, finish=False)
    data = bytearray(writer.path.read_bytes())
    middle = (ends[3] + ends[4]) // 2  # inside sample 4's chunk (raw image bytes: zstd keeps
    data[middle : middle + 4096] = bytes(range(256)) * 16  # them verbatim, so it decompresses)
    writer.path.write_bytes(bytes(data))
    (repair,) = repair_unfinished(tmp_path)
    assert repair.kept == 7
    assert any("CRC" in d for d in repair.damage) and any("samples 4 " in d for d in repair.damage)
    assert repair.quarantined is not None and repair.quarantined.read_bytes() == bytes(data)
    kept = [s.record.sample_id for s in scan_shard(path, validate_crcs=True).samples]
    assert kept == [s[0].sample_id for i, s in enumerate(samples) if i != 4]


def test_a_torn_beginning_holds_nothing_and_is_removed_quietly(tmp_path: Path) -> None:
    (tmp_path / f"r0000_p000{INPROGRESS_SUFFIX}").write_bytes(b"\x89MCAP")
    assert repair_unfinished(tmp_path) == []
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("damage", ["truncated", "garbage_after", "random", "empty", "name"])
def test_load_index_lists_unreadable_files_and_reads_the_rest(tmp_path: Path, damage: str) -> None:
    write_shard(tmp_path / "r0000_p000.mcap", 2)
    bad = tmp_path / ("foo.mcap" if damage == "name" else "r0001_p000.mcap")
    write_shard(bad, 2)
    data = bad.read_bytes()
    bad.write_bytes(
        {
            "truncated": data[: len(data) * 2 // 3],
            "garbage_after": data + b"\x07garbage" * 50,
            "random": np.random.default_rng(1).bytes(5000),
            "empty": b"",
            "name": data,
        }[damage]
    )
    index = load_index(tmp_path)
    assert index.acknowledged == 2 and index.shards == 1
    assert [path for path, _ in index.unreadable] == [bad]
