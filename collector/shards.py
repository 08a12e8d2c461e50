"""Crash-safe MCAP shards: write, acknowledge, finish, and repair what a crash left unfinished.

A sample is acknowledged only when its five messages are written, the chunk is closed
(``Writer.flush``) and the file is fsynced, so a SIGKILL at any instant loses at most the sample
in flight. A shard being written is named ``*.mcap.inprogress``; finishing writes the summary,
fsyncs and renames it to ``*.mcap``. At start-up :func:`repair_unfinished` copies the complete
samples of every ``.inprogress`` file into a finished file and atomically replaces it.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import IO

from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set

from schemas.shard_scan import ShardScan, scan_shard
from schemas.shards import (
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

# Big enough that one sample (about 300 kB raw) never splits across chunks; each sample closes
# its own chunk on acknowledgement anyway.
CHUNK_SIZE = 4 * 1024 * 1024
LIBRARY = "ssvtp-collector"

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


def fsync_dir(directory: Path) -> None:
    """Make a rename or a new file in ``directory`` durable."""
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class ShardWriter:
    """One shard being written. Use ``start()``, then ``write_*``, then ``finish()``."""

    def __init__(self, final_path: Path) -> None:
        if not final_path.name.endswith(SHARD_SUFFIX):
            raise ValueError(f"shard names end in {SHARD_SUFFIX}: {final_path}")
        self.final_path = final_path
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
        self._stream = self.path.open("xb")
        self._writer = Writer(self._stream, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library=LIBRARY)
        for topic, message_type in _PROTO_TOPICS.items():
            schema_id = self._writer.register_schema(
                name=message_type.DESCRIPTOR.full_name,  # type: ignore[attr-defined]
                encoding=SchemaEncoding.Protobuf,
                data=build_file_descriptor_set(message_type).SerializeToString(),
            )
            self._channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding=MessageEncoding.Protobuf, schema_id=schema_id
            )
        for topic, model in _JSON_TOPICS.items():
            schema_id = self._writer.register_schema(
                name=f"ssvtp.{model.__name__}",
                encoding=SchemaEncoding.JSONSchema,
                data=json.dumps(model.model_json_schema()).encode(),
            )
            self._channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding=MessageEncoding.JSON, schema_id=schema_id
            )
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
        started = time.perf_counter()
        os.fsync(stream.fileno())
        self.last_fsync_s = time.perf_counter() - started
        if new_file:
            fsync_dir(self.path.parent)
        self.bytes_written = stream.tell()


def unfinished_shards(directory: Path) -> list[Path]:
    return sorted(directory.glob(f"*{INPROGRESS_SUFFIX}"))


def repair_unfinished(directory: Path) -> list[tuple[Path, int]]:
    """Finish every ``.inprogress`` shard in ``directory`` from its complete samples.

    Returns (final path, samples kept) per repaired file. A file whose finished twin already
    exists was repaired before a crash cut the clean-up short: the twin holds everything, so the
    leftover is removed. A file with no round metadata (killed before its first commit) is
    removed: it can hold no acknowledged sample.
    """
    repaired: list[tuple[Path, int]] = []
    for partial in unfinished_shards(directory):
        final = partial.with_name(partial.name[: -len(INPROGRESS_SUFFIX)] + SHARD_SUFFIX)
        if final.exists():
            partial.unlink()
            continue
        scan = scan_shard(partial)
        if scan.rig is None or scan.round is None:
            partial.unlink()
            fsync_dir(directory)
            continue
        _rewrite(scan, final)
        partial.unlink()
        fsync_dir(directory)
        repaired.append((final, len(scan.samples)))
    for leftover in directory.glob("*.mcap.repair"):
        leftover.unlink()
    return repaired


def _rewrite(scan: ShardScan, final: Path) -> None:
    assert scan.rig is not None and scan.round is not None
    temp = final.with_name(final.name + ".repair")
    temp.unlink(missing_ok=True)
    writer = ShardWriter(final)
    writer.path = temp  # write beside the final name, then rename over it
    writer.start(scan.rig, scan.round)
    if scan.background is not None:
        writer.write_background(scan.background, scan.background_log_time_ns)
    for sample in scan.samples:
        writer.write_sample(sample.record, sample.payloads)
    for skip in scan.skips:
        writer.write_skip(skip)
    writer.finish()
