"""Writing a finished shard in one go (imports): the collector's format, without its crash-safety.

The collector's writer (``collector.shards``) acknowledges each sample with an fsync because a
robot is at stake; an import can simply be redone, so it writes to a temporary name and renames
once the summary is written. The channels, schemas and records are the collector's
(``schemas.shards``); tests/dataset/test_public_layout.py checks that an imported shard
declares exactly the channels and schemas of a collected one.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import numpy.typing as npt
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set

from schemas.shards import (
    FRAME_CAMERA,
    FRAME_TACTILE,
    FRAME_WORKSPACE,
    METADATA_CONTENTS,
    METADATA_RIG,
    METADATA_ROUND,
    TOPIC_CAMERA_IMAGE,
    TOPIC_CAMERA_POSE,
    TOPIC_SAMPLE,
    TOPIC_SKIP,
    TOPIC_TACTILE_BACKGROUND,
    TOPIC_TACTILE_IMAGE,
    TOPIC_TACTILE_POSE,
    RigMetadata,
    RoundMetadata,
    SampleRecord,
    ShardContents,
    SkipRecord,
)
from schemas.wire import pose_in_frame, raw_image

CHUNK_SIZE = 4 * 1024 * 1024
LIBRARY = "ssvtp-dataset"

_PROTO_TOPICS: dict[str, type] = {
    TOPIC_CAMERA_IMAGE: RawImage,
    TOPIC_CAMERA_POSE: PoseInFrame,
    TOPIC_TACTILE_IMAGE: RawImage,
    TOPIC_TACTILE_POSE: PoseInFrame,
    TOPIC_TACTILE_BACKGROUND: RawImage,
}
_JSON_TOPICS: dict[str, type[SampleRecord] | type[SkipRecord]] = {
    TOPIC_SAMPLE: SampleRecord,
    TOPIC_SKIP: SkipRecord,
}

Pair = tuple[SampleRecord, npt.NDArray[np.uint8], npt.NDArray[np.uint8]]


def write_shard(
    path: Path, rig: RigMetadata, round_meta: RoundMetadata, samples: Iterable[Pair]
) -> int:
    """Write a finished, indexed shard at ``path`` (atomically); returns the sample count."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    ids: list[str] = []
    grid: list[int] = []
    with tmp.open("wb") as stream:
        writer = Writer(stream, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
        writer.start(profile="", library=LIBRARY)
        channels: dict[str, int] = {}
        for topic, message_type in _PROTO_TOPICS.items():
            schema_id = writer.register_schema(
                name=message_type.DESCRIPTOR.full_name,  # type: ignore[attr-defined]
                encoding=SchemaEncoding.Protobuf,
                data=build_file_descriptor_set(message_type).SerializeToString(),
            )
            channels[topic] = writer.register_channel(
                topic=topic, message_encoding=MessageEncoding.Protobuf, schema_id=schema_id
            )
        for topic, model in _JSON_TOPICS.items():
            schema_id = writer.register_schema(
                name=f"ssvtp.{model.__name__}",
                encoding=SchemaEncoding.JSONSchema,
                data=json.dumps(model.model_json_schema()).encode(),
            )
            channels[topic] = writer.register_channel(
                topic=topic, message_encoding=MessageEncoding.JSON, schema_id=schema_id
            )
        writer.add_metadata(METADATA_RIG, {"json": rig.model_dump_json()})
        writer.add_metadata(METADATA_ROUND, {"json": round_meta.model_dump_json()})
        writer.flush()  # type: ignore[no-untyped-call]
        for record, camera, tactile in samples:
            seq = record.shard_sequence
            stamp_c, stamp_t = record.camera_timestamp_ns, record.tactile_timestamp_ns
            messages = (
                (TOPIC_CAMERA_IMAGE, raw_image(camera, stamp_c, FRAME_CAMERA), stamp_c),
                (
                    TOPIC_CAMERA_POSE,
                    pose_in_frame(record.camera_pose, stamp_c, FRAME_WORKSPACE),
                    stamp_c,
                ),
                (TOPIC_TACTILE_IMAGE, raw_image(tactile, stamp_t, FRAME_TACTILE), stamp_t),
                (
                    TOPIC_TACTILE_POSE,
                    pose_in_frame(record.tactile_pose, stamp_t, FRAME_WORKSPACE),
                    stamp_t,
                ),
            )
            for topic, message, stamp in messages:
                writer.add_message(
                    channel_id=channels[topic],
                    log_time=stamp,
                    publish_time=stamp,
                    data=message.SerializeToString(),
                    sequence=seq,
                )
            writer.add_message(
                channel_id=channels[TOPIC_SAMPLE],
                log_time=stamp_t,
                publish_time=stamp_t,
                data=record.model_dump_json().encode(),
                sequence=seq,
            )
            writer.flush()  # type: ignore[no-untyped-call]  # one sample per chunk, as collected
            ids.append(record.sample_id)
            grid.append(record.grid_index)
        contents = ShardContents(
            round=round_meta.round, sample_ids=ids, grid_indices=grid, skipped=[]
        )
        writer.add_metadata(METADATA_CONTENTS, {"json": contents.model_dump_json()})
        writer.finish()  # type: ignore[no-untyped-call]
        stream.flush()
        os.fsync(stream.fileno())
    os.replace(tmp, path)
    return len(ids)
