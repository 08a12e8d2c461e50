"""Writing MCAP shards in the format of :mod:`schemas.shards`: one writer for every producer.

A sample is acknowledged only when its five messages are written, the chunk is closed
(``Writer.flush``) and, for a durable writer (the collector), the file is fsynced, so a SIGKILL
at any instant loses at most the sample in flight. A shard being written is named
``*.mcap.inprogress``; finishing writes the summary, fsyncs and renames it to ``*.mcap``.
A writer with ``durable=False`` (imports, which can simply be redone) skips the per-sample fsync.
The collector's repair of unfinished shards is in :mod:`collector.shards`.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import IO

import numpy as np
import numpy.typing as npt
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set

from schemas.files import fsync_dir
from schemas.shards import (
    CHANNEL_TOPICS,
    FRAME_CAMERA,
    FRAME_TACTILE,
    FRAME_WORKSPACE,
    INPROGRESS_SUFFIX,
    METADATA_CONTENTS,
    METADATA_RIG,
    METADATA_ROUND,
    SAMPLE_TOPICS,
    SHARD_SUFFIX,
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

# Big enough that one sample (about 300 kB raw) never splits across chunks; each sample closes
# its own chunk on acknowledgement anyway.
CHUNK_SIZE = 4 * 1024 * 1024
LIBRARY = "ssvtp"

_PROTO_TOPICS: dict[str, type] = {
    TOPIC_CAMERA_IMAGE: RawImage,
    TOPIC_CAMERA_POSE: PoseInFrame,
    TOPIC_TACTILE_IMAGE: RawImage,
    TOPIC_TACTILE_POSE: PoseInFrame,
    TOPIC_TACTILE_BACKGROUND: RawImage,
}
CAMERA_TOPICS = (TOPIC_CAMERA_IMAGE, TOPIC_CAMERA_POSE)
_JSON_TOPICS: dict[str, type[SampleRecord] | type[SkipRecord]] = {
    TOPIC_SAMPLE: SampleRecord,
    TOPIC_SKIP: SkipRecord,
}


def sample_payloads(
    record: SampleRecord, camera: npt.NDArray[np.uint8], tactile: npt.NDArray[np.uint8]
) -> dict[str, bytes]:
    """The four serialized data messages of one sample, stamped and framed as the format says."""
    stamp_c, stamp_t = record.camera_timestamp_ns, record.tactile_timestamp_ns
    return {
        TOPIC_CAMERA_IMAGE: raw_image(camera, stamp_c, FRAME_CAMERA).SerializeToString(),
        TOPIC_CAMERA_POSE: pose_in_frame(
            record.camera_pose, stamp_c, FRAME_WORKSPACE
        ).SerializeToString(),
        TOPIC_TACTILE_IMAGE: raw_image(tactile, stamp_t, FRAME_TACTILE).SerializeToString(),
        TOPIC_TACTILE_POSE: pose_in_frame(
            record.tactile_pose, stamp_t, FRAME_WORKSPACE
        ).SerializeToString(),
    }


class ShardWriter:
    """One shard being written. Use ``start()``, then ``write_*``, then ``finish()``."""

    def __init__(self, final_path: Path, durable: bool = True) -> None:
        if not final_path.name.endswith(SHARD_SUFFIX):
            raise ValueError(f"shard names end in {SHARD_SUFFIX}: {final_path}")
        self.final_path = final_path
        self.durable = durable
        self.path = final_path.with_name(final_path.name[: -len(SHARD_SUFFIX)] + INPROGRESS_SUFFIX)
        self._stream: IO[bytes] | None = None
        self._writer: Writer | None = None
        self._channels: dict[str, int] = {}
        self.bytes_written = 0
        self.last_fsync_s = 0.0
        self.round_index: int | None = None
        self.sample_ids: list[str] = []
        self.grid_indices: list[int] = []
        self.skipped: list[int] = []

    @property
    def samples(self) -> int:
        return len(self.sample_ids)

    # --- lifecycle ----------------------------------------------------------------------------

    def start(self, rig: RigMetadata, round_meta: RoundMetadata) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if not self.durable:  # a redo-able writer replaces what an interrupted run left
            self.path.unlink(missing_ok=True)
        self._stream = self.path.open("xb")
        self._writer = Writer(self._stream, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library=LIBRARY)
        for topic in CHANNEL_TOPICS:  # this order gives every shard the same channel ids
            if topic in _PROTO_TOPICS:
                message_type = _PROTO_TOPICS[topic]
                schema_id = self._writer.register_schema(
                    name=message_type.DESCRIPTOR.full_name,  # type: ignore[attr-defined]
                    encoding=SchemaEncoding.Protobuf,
                    data=build_file_descriptor_set(message_type).SerializeToString(),
                )
                encoding = MessageEncoding.Protobuf
            else:
                model = _JSON_TOPICS[topic]
                schema_id = self._writer.register_schema(
                    name=f"ssvtp.{model.__name__}",
                    encoding=SchemaEncoding.JSONSchema,
                    data=json.dumps(model.model_json_schema()).encode(),
                )
                encoding = MessageEncoding.JSON
            self._channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding=encoding, schema_id=schema_id
            )
        if list(self._channels.values()) != list(range(1, len(CHANNEL_TOPICS) + 1)):
            raise RuntimeError(f"mcap numbered the channels {self._channels}, not 1..n in order")
        self.round_index = round_meta.round
        self._writer.add_metadata(METADATA_RIG, {"json": rig.model_dump_json()})
        self._writer.add_metadata(METADATA_ROUND, {"json": round_meta.model_dump_json()})
        self._commit(new_file=True)

    def finish(self) -> Path:
        """Write the summary, fsync, and rename to the finished name. Returns the final path."""
        writer, stream = self._require_open()
        assert self.round_index is not None
        contents = ShardContents(
            round=self.round_index,
            sample_ids=self.sample_ids,
            grid_indices=self.grid_indices,
            skipped=self.skipped,
        )
        writer.add_metadata(METADATA_CONTENTS, {"json": contents.model_dump_json()})
        writer.finish()  # type: ignore[no-untyped-call]
        stream.flush()
        os.fsync(stream.fileno())
        stream.close()
        os.replace(self.path, self.final_path)
        fsync_dir(self.final_path.parent)
        self._writer = self._stream = None
        return self.final_path

    def abandon(self) -> None:
        """Close without finishing; the file stays ``.inprogress`` for repair at next start."""
        if self._stream is not None:
            self._stream.close()
        self._writer = self._stream = None

    @property
    def is_open(self) -> bool:
        return self._writer is not None

    # --- content ------------------------------------------------------------------------------

    def write_background(self, image: bytes, timestamp_ns: int) -> None:
        """The round's no-contact tactile frame (a serialized ``foxglove.RawImage``)."""
        self._write(TOPIC_TACTILE_BACKGROUND, image, timestamp_ns, 0)
        self._commit()

    def write_sample(self, record: SampleRecord, payloads: dict[str, bytes]) -> None:
        """Write all of one sample and make it durable; on return it is acknowledged.

        ``payloads`` maps each of :data:`~schemas.shards.SAMPLE_TOPICS` to its serialized
        message (see :mod:`schemas.wire`).
        """
        seq = record.shard_sequence
        for topic in SAMPLE_TOPICS:
            stamp = (
                record.camera_timestamp_ns
                if topic in CAMERA_TOPICS
                else record.tactile_timestamp_ns
            )
            self._write(topic, payloads[topic], stamp, seq)
        # the commit marker goes last: a reader ignores a sample without it
        self._write(
            TOPIC_SAMPLE, record.model_dump_json().encode(), record.tactile_timestamp_ns, seq
        )
        self._commit()
        self.sample_ids.append(record.sample_id)
        self.grid_indices.append(record.grid_index)

    def write_skip(self, record: SkipRecord) -> None:
        self._write(TOPIC_SKIP, record.model_dump_json().encode(), record.timestamp_ns, 0)
        self._commit()
        self.skipped.append(record.grid_index)

    # --- internals ----------------------------------------------------------------------------

    def _require_open(self) -> tuple[Writer, IO[bytes]]:
        if self._writer is None or self._stream is None:
            raise RuntimeError("shard is not open")
        return self._writer, self._stream

    def _write(self, topic: str, data: bytes, log_time_ns: int, sequence: int) -> None:
        writer, _ = self._require_open()
        writer.add_message(
            channel_id=self._channels[topic],
            log_time=log_time_ns,
            publish_time=log_time_ns,
            data=data,
            sequence=sequence,
        )

    def _commit(self, new_file: bool = False) -> None:
        writer, stream = self._require_open()
        writer.flush()  # type: ignore[no-untyped-call]  # closes the chunk and hands the bytes to the OS
        if self.durable:
            started = time.perf_counter()
            os.fsync(stream.fileno())
            self.last_fsync_s = time.perf_counter() - started
            if new_file:
                fsync_dir(self.path.parent)
        self.bytes_written = stream.tell()
