"""Reading shards: an index of every committed sample, random access, decoding to numpy.

The index of a finished shard comes from its summary (chunk indexes, the ``/sample`` message index
of each chunk, the metadata records) without decompressing anything. A file with no summary (a
shard still being written, or one a crash cut short) is walked record by record in file order:
every complete chunk counts and the torn tail is ignored, which is what the collector's
``schemas.shard_scan`` does for repair.

A sample is read by decompressing its chunk; the last chunk read per shard is kept, so iterating
in order decompresses each chunk exactly once. File handles are opened lazily per process, so a
reader pickled into DataLoader workers opens its own files in each worker.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import struct
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Message, MessageIndex, Metadata
from mcap.stream_reader import CRCValidationError, breakup_chunk

from dataset.errors import ShardReadError
from schemas.geometry import Pose
from schemas.shard_scan import metadata_json
from schemas.shards import (
    INPROGRESS_SUFFIX,
    METADATA_CONTENTS,
    METADATA_RIG,
    METADATA_ROUND,
    SAMPLE_TOPICS,
    SHARD_DIR,
    SHARD_SUFFIX,
    TOPIC_CAMERA_IMAGE,
    TOPIC_CAMERA_POSE,
    TOPIC_SAMPLE,
    TOPIC_TACTILE_BACKGROUND,
    TOPIC_TACTILE_IMAGE,
    TOPIC_TACTILE_POSE,
    RigMetadata,
    RoundMetadata,
    SampleRecord,
    ShardContents,
)
from schemas.wire import decode_pose, decode_raw_image

MAGIC = b"\x89MCAP0\r\n"
MEDIAN_FRAMES = 32  # frames of a round whose median stands in for a missing background
_RECORD_HEAD = struct.Struct("<BQ")

U8 = npt.NDArray[np.uint8]


@dataclass(frozen=True)
class SampleRef:
    """Where one committed sample lives: enough to read it without any other index."""

    shard: int  # position in the reader's shard list
    chunk_offset: int  # of the chunk record (opcode byte) in the file
    chunk_length: int  # whole record, opcode and length prefix included
    position: int  # the k-th committed sample of that chunk
    sample_id: str
    round: int


@dataclass
class ShardIndex:
    path: Path
    finished: bool  # it has a summary (an unfinished file was walked linearly)
    rig: RigMetadata | None
    round: RoundMetadata | None
    topics: dict[int, str]  # channel id -> topic
    refs: list[SampleRef] = field(default_factory=list)
    tail_error: str | None = None  # why a linear walk stopped before a footer
    # the chunk (offset, whole record length) holding the round's no-contact tactile frame
    background_chunk: tuple[int, int] | None = None


@dataclass
class Sample:
    """One aligned pair, decoded. Images are read-only views of the decompressed chunk."""

    record: SampleRecord
    camera: U8  # (H, W) mono8
    tactile: U8  # (320, 240, 3) rgb8
    camera_pose_msg: Pose | None
    tactile_pose_msg: Pose | None
    shard: Path

    @property
    def sample_id(self) -> str:
        return self.record.sample_id

    @property
    def round(self) -> int:
        return self.record.round

    @property
    def surface(self) -> str:
        return self.record.surface

    @property
    def poses_known(self) -> bool:
        return self.record.measured

    @property
    def camera_pose(self) -> Pose | None:
        """None for imported samples, whose records hold placeholders, not measurements."""
        return self.record.camera_pose if self.poses_known else None

    @property
    def tactile_pose(self) -> Pose | None:
        return self.record.tactile_pose if self.poses_known else None

    @property
    def contact_force_n(self) -> float | None:
        return self.record.contact_force_n if self.poses_known else None


def is_shard_file(path: Path) -> bool:
    return path.name.endswith(SHARD_SUFFIX) or path.name.endswith(INPROGRESS_SUFFIX)


def _metadata_into(
    index: ShardIndex, record: Metadata, contents: list[ShardContents], path: Path
) -> None:
    try:
        if record.name == METADATA_RIG:
            index.rig = RigMetadata.model_validate(metadata_json(record))
        elif record.name == METADATA_ROUND:
            index.round = RoundMetadata.model_validate(metadata_json(record))
        elif record.name == METADATA_CONTENTS:
            contents.append(ShardContents.model_validate(metadata_json(record)))
    except ValueError as err:
        raise ShardReadError(f"{path}: bad {record.name} metadata: {err}") from err


def index_shard(path: Path, shard: int = 0) -> ShardIndex:
    """Index one shard: from its summary when it has one, else by a linear walk."""
    if path.name.endswith(SHARD_SUFFIX):
        try:
            return _index_from_summary(path, shard)
        except ShardReadError:
            raise
        except Exception:  # no usable summary (killed before finish): fall back to the walk
            pass
    return _index_linear(path, shard)


def _index_from_summary(path: Path, shard: int) -> ShardIndex:
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        if summary is None:
            raise ValueError("no summary")
        index = ShardIndex(
            path=path,
            finished=True,
            rig=None,
            round=None,
            topics={cid: ch.topic for cid, ch in summary.channels.items()},
        )
        contents: list[ShardContents] = []
        for record in reader.iter_metadata():
            _metadata_into(index, record, contents, path)
        sample_channels = [cid for cid, topic in index.topics.items() if topic == TOPIC_SAMPLE]
        background_channels = {
            cid for cid, topic in index.topics.items() if topic == TOPIC_TACTILE_BACKGROUND
        }
        round_index = index.round.round if index.round is not None else -1
        ids = contents[0].sample_ids if contents else []
        k = 0
        for chunk in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            if index.background_chunk is None and background_channels & set(
                chunk.message_index_offsets
            ):
                index.background_chunk = (chunk.chunk_start_offset, chunk.chunk_length)
            count = 0
            for cid in sample_channels:
                offset = chunk.message_index_offsets.get(cid)
                if offset is None:
                    continue
                f.seek(offset)
                count += len(_read_message_index(f, path).records)
            for position in range(count):
                sample_id = ids[k] if k < len(ids) else f"{path.stem}#{k}"
                index.refs.append(
                    SampleRef(
                        shard,
                        chunk.chunk_start_offset,
                        chunk.chunk_length,
                        position,
                        sample_id,
                        round_index,
                    )
                )
                k += 1
        if ids and len(ids) != k:
            raise ShardReadError(
                f"{path}: its contents record lists {len(ids)} samples, its chunks hold {k}"
            )
        return index


def _read_message_index(f: io.BufferedReader, path: Path) -> MessageIndex:
    head = f.read(_RECORD_HEAD.size)
    opcode, length = _RECORD_HEAD.unpack(head)
    if opcode != Opcode.MESSAGE_INDEX:
        raise ShardReadError(f"{path}: the summary points at a record that is no message index")
    return MessageIndex.read(ReadDataStream(io.BytesIO(f.read(length))))  # type: ignore[no-any-return]


def _index_linear(path: Path, shard: int) -> ShardIndex:
    """Walk the records in file order; complete chunks count, a torn tail is tolerated."""
    index = ShardIndex(path=path, finished=False, rig=None, round=None, topics={})
    contents: list[ShardContents] = []
    with path.open("rb") as f:
        if f.read(len(MAGIC)) != MAGIC:
            index.tail_error = "no MCAP magic (empty or not an MCAP file)"
            return index
        k = 0
        while True:
            offset = f.tell()
            head = f.read(_RECORD_HEAD.size)
            if len(head) < _RECORD_HEAD.size:
                if head:
                    index.tail_error = "torn record header at the end"
                break
            opcode, length = _RECORD_HEAD.unpack(head)
            body = f.read(length)
            if len(body) < length:
                index.tail_error = f"torn record (opcode {opcode:#x}) at the end"
                break
            if opcode == Opcode.FOOTER:
                index.finished = True
                break
            try:
                if opcode == Opcode.CHANNEL:
                    channel = Channel.read(ReadDataStream(io.BytesIO(body)))
                    index.topics[channel.id] = channel.topic
                elif opcode == Opcode.METADATA:
                    record = Metadata.read(ReadDataStream(io.BytesIO(body)))
                    _metadata_into(index, record, contents, path)
                elif opcode == Opcode.CHUNK:
                    chunk = Chunk.read(ReadDataStream(io.BytesIO(body)))
                    records = breakup_chunk(chunk)
                    for r in records:
                        if isinstance(r, Channel):
                            index.topics[r.id] = r.topic
                    committed = _committed(records, index.topics)
                    if index.background_chunk is None and _background_in(records, index.topics):
                        index.background_chunk = (offset, _RECORD_HEAD.size + length)
                    round_index = index.round.round if index.round is not None else -1
                    for position, (record_json, _) in enumerate(committed):
                        sample_id = _sample_id_of(record_json) or f"{path.stem}#{k}"
                        index.refs.append(
                            SampleRef(
                                shard,
                                offset,
                                _RECORD_HEAD.size + length,
                                position,
                                sample_id,
                                round_index,
                            )
                        )
                        k += 1
            except ShardReadError:
                raise
            except Exception as err:  # a complete record that does not parse: stop here
                index.tail_error = f"unreadable record at byte {offset}: {err}"
                break
    return index


_SAMPLE_ID = re.compile(rb'"sample_id"\s*:\s*"([^"]*)"')


def _sample_id_of(record_json: bytes) -> str | None:
    match = _SAMPLE_ID.search(record_json)
    return match.group(1).decode() if match else None


def _background_in(records: Sequence[object], topics: dict[int, str]) -> bytes | None:
    """The serialized no-contact frame among a chunk's records, if it holds one."""
    for record in records:
        if (
            isinstance(record, Message)
            and topics.get(record.channel_id) == TOPIC_TACTILE_BACKGROUND
        ):
            return bytes(record.data)
    return None


def _committed(
    records: Sequence[object], topics: dict[int, str]
) -> list[tuple[bytes, dict[str, bytes]]]:
    """The committed samples of one chunk, in order: (/sample JSON, topic -> payload)."""
    pending: dict[int, dict[str, bytes]] = {}
    out: list[tuple[bytes, dict[str, bytes]]] = []
    for record in records:
        if not isinstance(record, Message):
            continue
        topic = topics.get(record.channel_id)
        if topic in SAMPLE_TOPICS:
            pending.setdefault(record.sequence, {})[topic] = record.data
        elif topic == TOPIC_SAMPLE:
            parts = pending.pop(record.sequence, {})
            if all(t in parts for t in SAMPLE_TOPICS):
                out.append((record.data, parts))
    return out


def decode_image(payload: bytes) -> U8:
    message = RawImage()
    message.ParseFromString(payload)
    return decode_raw_image(message)


def _decode_pose(payload: bytes) -> Pose:
    message = PoseInFrame()
    message.ParseFromString(payload)
    return decode_pose(message)


class ShardReader:
    """Random access to the samples of a list of indexed shards."""

    def __init__(self, shards: Sequence[ShardIndex], validate_crcs: bool = False) -> None:
        self.shards = list(shards)
        self.refs: list[SampleRef] = [ref for s in self.shards for ref in s.refs]
        self.validate_crcs = validate_crcs
        self._pid = -1
        self._fds: dict[int, int] = {}
        self._cache: dict[int, tuple[int, list[tuple[bytes, dict[str, bytes]]]]] = {}
        self._backgrounds: dict[int, U8 | None] = {}
        self._round_medians: dict[int, U8] = {}

    # -- pickling for DataLoader workers: the index travels, open files and caches do not ----

    def __getstate__(self) -> dict[str, object]:
        state = self.__dict__.copy()
        state.update(_pid=-1, _fds={}, _cache={}, _backgrounds={}, _round_medians={})
        return state

    def __setstate__(self, state: dict[str, object]) -> None:
        self.__dict__.update(state)

    def close(self) -> None:
        if self._pid == os.getpid():
            for fd in self._fds.values():
                os.close(fd)
        self._fds, self._cache = {}, {}

    def __del__(self) -> None:
        with contextlib.suppress(Exception):  # at interpreter shutdown nothing is left to do
            self.close()

    def _fd(self, shard: int) -> int:
        if self._pid != os.getpid():  # a forked worker must not share the parent's offsets/cache
            self._pid, self._fds, self._cache = os.getpid(), {}, {}
        fd = self._fds.get(shard)
        if fd is None:
            try:
                fd = os.open(self.shards[shard].path, os.O_RDONLY)
            except OSError as err:
                raise ShardReadError(f"cannot open {self.shards[shard].path}: {err}") from err
            self._fds[shard] = fd
        return fd

    # -- access -------------------------------------------------------------------------------

    def __len__(self) -> int:
        return len(self.refs)

    def __getitem__(self, i: int) -> Sample:
        return self.read(self.refs[i])

    def __iter__(self) -> Iterator[Sample]:
        for ref in self.refs:
            yield self.read(ref)

    def raw(self, ref: SampleRef) -> tuple[bytes, dict[str, bytes]]:
        """The /sample JSON and the serialized messages of one sample (no protobuf decoding)."""
        fd = self._fd(ref.shard)
        cached = self._cache.get(ref.shard)
        if cached is None or cached[0] != ref.chunk_offset:
            committed = self._read_chunk(ref, fd)
            self._cache[ref.shard] = (ref.chunk_offset, committed)
        else:
            committed = cached[1]
        if ref.position >= len(committed):
            raise ShardReadError(
                f"{self.shards[ref.shard].path}: sample {ref.sample_id} is missing from its chunk"
            )
        return committed[ref.position]

    def _read_chunk(self, ref: SampleRef, fd: int) -> list[tuple[bytes, dict[str, bytes]]]:
        shard = self.shards[ref.shard]
        records = self._chunk_records(shard, fd, ref.chunk_offset, ref.chunk_length)
        return _committed(records, shard.topics)

    def _chunk_records(
        self, shard: ShardIndex, fd: int, offset: int, record_length: int
    ) -> list[object]:
        data = os.pread(fd, record_length, offset)
        if len(data) != record_length:
            raise ShardReadError(f"{shard.path}: truncated at byte {offset}")
        opcode, length = _RECORD_HEAD.unpack_from(data)
        if opcode != Opcode.CHUNK or length != record_length - _RECORD_HEAD.size:
            raise ShardReadError(f"{shard.path}: no chunk at byte {offset}")
        try:
            chunk = Chunk.read(ReadDataStream(io.BytesIO(memoryview(data)[_RECORD_HEAD.size :])))
            return list(breakup_chunk(chunk, validate_crc=self.validate_crcs))
        except CRCValidationError as err:
            raise ShardReadError(
                f"{shard.path}: CRC mismatch in the chunk at byte {offset}: {err}"
            ) from err
        except Exception as err:
            raise ShardReadError(f"{shard.path}: unreadable chunk at byte {offset}: {err}") from err

    def background(self, i: int) -> U8 | None:
        """The no-contact tactile frame recorded for sample ``i``'s shard (its round's), or None
        where the shard has none (imported data, shards written before backgrounds were)."""
        shard_no = self.refs[i].shard
        if shard_no not in self._backgrounds:
            shard = self.shards[shard_no]
            frame = None
            if shard.background_chunk is not None:
                offset, length = shard.background_chunk
                records = self._chunk_records(shard, self._fd(shard_no), offset, length)
                payload = _background_in(records, shard.topics)
                frame = decode_image(payload) if payload is not None else None
            self._backgrounds[shard_no] = frame
        return self._backgrounds[shard_no]

    def no_contact_frame(self, i: int) -> U8:
        """Sample ``i``'s no-contact reference: the recorded :meth:`background`, or where the
        shard has none (imported public data) the per-pixel median of up to
        ``MEDIAN_FRAMES`` tactile frames of its round, the stand-in PyTouch-style tools use."""
        recorded = self.background(i)
        if recorded is not None:
            return recorded
        round_index = self.refs[i].round
        if round_index not in self._round_medians:
            members = [k for k, ref in enumerate(self.refs) if ref.round == round_index]
            step = max(1, len(members) // MEDIAN_FRAMES)
            frames = [self.images(k)[1] for k in members[::step][:MEDIAN_FRAMES]]
            median = np.median(np.stack(frames), axis=0)
            self._round_medians[round_index] = np.asarray(np.rint(median), np.uint8)
        return self._round_medians[round_index]

    def read(self, ref: SampleRef) -> Sample:
        record_json, parts = self.raw(ref)
        path = self.shards[ref.shard].path
        try:
            record = SampleRecord.model_validate_json(record_json)
            return Sample(
                record=record,
                camera=decode_image(parts[TOPIC_CAMERA_IMAGE]),
                tactile=decode_image(parts[TOPIC_TACTILE_IMAGE]),
                camera_pose_msg=_decode_pose(parts[TOPIC_CAMERA_POSE]),
                tactile_pose_msg=_decode_pose(parts[TOPIC_TACTILE_POSE]),
                shard=path,
            )
        except Exception as err:
            raise ShardReadError(f"{path}: sample {ref.sample_id} does not decode: {err}") from err

    def record(self, i: int) -> SampleRecord:
        """Sample ``i``'s record alone, without decoding its images."""
        record_json, _ = self.raw(self.refs[i])
        return SampleRecord.model_validate_json(record_json)

    def images(self, i: int) -> tuple[U8, U8, SampleRecord]:
        """Just the two images and the record: the loader's hot path."""
        record_json, parts = self.raw(self.refs[i])
        return (
            decode_image(parts[TOPIC_CAMERA_IMAGE]),
            decode_image(parts[TOPIC_TACTILE_IMAGE]),
            SampleRecord.model_validate_json(record_json),
        )

    def rounds(self) -> list[int]:
        return sorted({ref.round for ref in self.refs})

    def indices_of_rounds(self, rounds: Sequence[int]) -> list[int]:
        wanted = set(rounds)
        return [i for i, ref in enumerate(self.refs) if ref.round in wanted]


def data_dir_shards(data_dir: Path, include_unfinished: bool = True) -> list[Path]:
    """The shard files of a data directory, finished first in name order."""
    folder = data_dir / SHARD_DIR
    if not folder.is_dir():
        return []
    finished = sorted(folder.glob(f"*{SHARD_SUFFIX}"))
    unfinished = sorted(folder.glob(f"*{INPROGRESS_SUFFIX}")) if include_unfinished else []
    return finished + unfinished


def open_shards(paths: Sequence[Path], validate_crcs: bool = False) -> ShardReader:
    return ShardReader([index_shard(p, i) for i, p in enumerate(paths)], validate_crcs)
