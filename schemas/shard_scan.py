"""Linear reads of one shard, shared by the collector and the dataset reader.

The indexed MCAP reader returns nothing from a file that was never finished; reading records in
file order returns every complete chunk and then fails on the torn one. :func:`scan_shard` does
the latter, groups messages into samples by their ``sequence`` number and keeps only samples
whose ``/sample`` commit record and all four data messages are present.

:func:`recover_shard` is the repair's read of a file that may be damaged anywhere: it checks every
chunk's CRC and drops (and names) a chunk that fails it, and after bytes that do not parse it goes
on at the next record whose layout is consistent, so a damaged start or middle costs only the
samples that lie in it.
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk

from schemas.shards import (
    CHANNEL_TOPICS,
    METADATA_CONTENTS,
    METADATA_RIG,
    METADATA_ROUND,
    SAMPLE_TOPICS,
    TOPIC_SAMPLE,
    TOPIC_SKIP,
    TOPIC_TACTILE_BACKGROUND,
    RigMetadata,
    RoundMetadata,
    SampleRecord,
    SkipRecord,
)


@dataclass
class ScannedSample:
    record: SampleRecord
    log_time_ns: int
    payloads: dict[str, bytes]  # topic -> serialized message; empty when payloads were not kept


@dataclass
class ShardScan:
    path: Path
    rig: RigMetadata | None = None
    round: RoundMetadata | None = None
    background: bytes | None = None  # serialized foxglove.RawImage
    background_log_time_ns: int = 0
    samples: list[ScannedSample] = field(default_factory=list)
    skips: list[SkipRecord] = field(default_factory=list)
    finished: bool = False  # the footer was reached
    tail_error: str | None = None  # why reading stopped early, for an unfinished file
    # what recover_shard had to skip: chunks failing their CRC, bytes that do not parse
    damage: list[str] = field(default_factory=list)

    @property
    def empty(self) -> bool:
        """Nothing of a round in it: no sample, skip or background."""
        return not self.samples and not self.skips and self.background is None

    def missing_sequences(self) -> list[int]:
        """Sample sequence numbers below the highest one found that are not there."""
        present = {s.record.shard_sequence for s in self.samples}
        return sorted(set(range(max(present, default=-1))) - present)


def metadata_json(record: Metadata) -> dict[str, object]:
    value: dict[str, object] = json.loads(record.metadata["json"])
    return value


def scan_shard(path: Path, keep_payloads: bool = True, validate_crcs: bool = False) -> ShardScan:
    scan = ShardScan(path=path)
    topics: dict[int, str] = {}
    pending: dict[int, dict[str, bytes]] = {}
    with path.open("rb") as stream:
        try:
            for record in StreamReader(stream, validate_crcs=validate_crcs).records:
                if isinstance(record, Channel):
                    topics[record.id] = record.topic
                elif isinstance(record, Message):
                    _take_message(scan, topics, pending, record, keep_payloads)
                elif isinstance(record, Metadata):
                    if record.name == METADATA_RIG:
                        scan.rig = RigMetadata.model_validate(metadata_json(record))
                    elif record.name == METADATA_ROUND:
                        scan.round = RoundMetadata.model_validate(metadata_json(record))
                elif isinstance(record, Footer):
                    scan.finished = True
        except CRCValidationError:
            raise
        except Exception as err:  # a torn tail: everything before it stands
            scan.tail_error = f"{type(err).__name__}: {err}"
    return scan


def _take_message(
    scan: ShardScan,
    topics: dict[int, str],
    pending: dict[int, dict[str, bytes]],
    message: Message,
    keep_payloads: bool,
) -> None:
    topic = topics.get(message.channel_id)
    if topic is None:
        return
    if topic in SAMPLE_TOPICS:
        pending.setdefault(message.sequence, {})[topic] = message.data if keep_payloads else b""
    elif topic == TOPIC_SAMPLE:
        parts = pending.pop(message.sequence, {})
        if all(t in parts for t in SAMPLE_TOPICS):
            record = SampleRecord.model_validate_json(message.data)
            scan.samples.append(
                ScannedSample(record, message.log_time, parts if keep_payloads else {})
            )
    elif topic == TOPIC_SKIP:
        scan.skips.append(SkipRecord.model_validate_json(message.data))
    elif topic == TOPIC_TACTILE_BACKGROUND:
        scan.background = message.data if keep_payloads else b""
        scan.background_log_time_ns = message.log_time


# --- recovery: every readable record of a possibly damaged file -------------------------------

MCAP_MAGIC = b"\x89MCAP0\r\n"
_RECORD_HEAD = 9  # opcode (1 byte) and length (8)
_MAX_CHUNK_BYTES = 256 * 1024 * 1024  # ours are a few MB; a larger claim is a damaged header
_OUR_METADATA = {METADATA_RIG.encode(), METADATA_ROUND.encode(), METADATA_CONTENTS.encode()}
_COMPRESSIONS = {b"", b"zstd", b"lz4"}
_RECORD_TYPES: dict[int, type[McapRecord]] = {
    Opcode.HEADER: Header,
    Opcode.FOOTER: Footer,
    Opcode.SCHEMA: Schema,
    Opcode.CHANNEL: Channel,
    Opcode.MESSAGE: Message,
    Opcode.CHUNK: Chunk,
    Opcode.MESSAGE_INDEX: MessageIndex,
    Opcode.CHUNK_INDEX: ChunkIndex,
    Opcode.ATTACHMENT: Attachment,
    Opcode.ATTACHMENT_INDEX: AttachmentIndex,
    Opcode.STATISTICS: Statistics,
    Opcode.METADATA: Metadata,
    Opcode.METADATA_INDEX: MetadataIndex,
    Opcode.SUMMARY_OFFSET: SummaryOffset,
    Opcode.DATA_END: DataEnd,
}
_KNOWN_OPCODES = set(_RECORD_TYPES)


def recover_shard(path: Path) -> ShardScan:
    """Every sample of ``path`` that a careful linear read can still vouch for.

    Records are walked in file order. A chunk that fails to decompress or fails its CRC is
    dropped; bytes that do not parse are skipped up to the next chunk or metadata record whose
    layout is consistent; garbage after the end of a finished file is noted. Each goes into
    ``damage``. A torn last record with nothing readable after it is the ordinary end of a file
    killed mid-write (``tail_error``), not damage. Channel ids default to the writer's fixed
    order (:data:`~schemas.shards.CHANNEL_TOPICS`) in case the Channel records were lost.
    """
    data = path.read_bytes()
    scan = ShardScan(path=path)
    topics = dict(enumerate(CHANNEL_TOPICS, start=1))
    pending: dict[int, dict[str, bytes]] = {}
    if data.startswith(MCAP_MAGIC):
        pos: int | None = len(MCAP_MAGIC)
    elif MCAP_MAGIC.startswith(data):
        scan.tail_error = "the file ends inside the MCAP magic"
        return scan
    else:
        pos = _next_record(data, 0)
        _skipped(scan, 0, pos, len(data), "the start is not an MCAP file's")
    while pos is not None and pos < len(data):
        opcode, end = _record_bounds(data, pos)
        if opcode not in _KNOWN_OPCODES or end > len(data):
            resume = _next_record(data, pos + 1)
            if resume is None and opcode in _KNOWN_OPCODES:
                scan.tail_error = f"the record at byte {pos} is torn (file ends at {len(data)})"
            else:
                _skipped(scan, pos, resume, len(data), "do not parse as records")
            pos = resume
            continue
        try:
            record = _parse_record(data, pos, opcode, end)
            if isinstance(record, Chunk):
                _take_chunk(scan, topics, pending, record, pos, end)
            elif isinstance(record, Metadata):
                _take_metadata(scan, record)
            elif isinstance(record, Channel):
                topics[record.id] = record.topic
        except Exception as err:  # fields that do not parse, or a length they do not fill
            resume = _next_record(data, pos + 1)
            _skipped(scan, pos, resume, len(data), f"do not parse ({type(err).__name__})")
            pos = resume
            continue
        pos = end
        if isinstance(record, Footer):
            scan.finished = True
            if data[end:] != MCAP_MAGIC:
                scan.damage.append(f"{len(data) - end} bytes after the footer are not its magic")
            break
    return scan


def _parse_record(data: bytes, pos: int, opcode: int, end: int) -> McapRecord:
    """The record at ``pos``; raises unless its fields fill exactly the length it declares
    (the writer never pads, so a damaged length cannot make the walk skip good records)."""
    length = end - pos - _RECORD_HEAD
    body = ReadDataStream(BytesIO(data[pos + _RECORD_HEAD : end]))
    kind = _RECORD_TYPES[opcode]
    record: McapRecord = (
        Message.read(body, length) if kind is Message else kind.read(body)  # type: ignore[attr-defined]  # every record type has read()
    )
    if body.count != length:
        raise ValueError(f"{kind.__name__} fills {body.count} of its {length} bytes")
    return record


def _record_bounds(data: bytes, pos: int) -> tuple[int, int]:
    if len(data) - pos < _RECORD_HEAD:
        return data[pos], len(data) + 1  # too short for a record head: torn
    (length,) = struct.unpack_from("<Q", data, pos + 1)
    return data[pos], pos + _RECORD_HEAD + length


def _skipped(scan: ShardScan, start: int, resume: int | None, size: int, why: str) -> None:
    stop = size if resume is None else resume
    scan.damage.append(f"bytes {start}-{stop} {why}; skipped")


def _take_chunk(
    scan: ShardScan,
    topics: dict[int, str],
    pending: dict[int, dict[str, bytes]],
    chunk: Chunk,
    start: int,
    end: int,
) -> None:
    try:
        if chunk.uncompressed_size > _MAX_CHUNK_BYTES:
            raise ValueError(f"claims {chunk.uncompressed_size} bytes uncompressed")
        records = breakup_chunk(chunk, validate_crc=True)
    except Exception as err:  # CRC mismatch, a zstd error, a record that does not parse
        why = "failed its CRC" if isinstance(err, CRCValidationError) else f"is unreadable ({err})"
        scan.damage.append(f"the chunk at bytes {start}-{end} {why}; dropped")
        return
    for record in records:
        if isinstance(record, Channel):
            topics[record.id] = record.topic
        elif isinstance(record, Message):
            try:
                _take_message(scan, topics, pending, record, True)
            except ValueError as err:  # a commit record that does not validate
                scan.damage.append(f"a record in the chunk at byte {start} is invalid: {err}")


def _take_metadata(scan: ShardScan, record: Metadata) -> None:
    if record.name == METADATA_RIG:
        scan.rig = RigMetadata.model_validate(metadata_json(record))
    elif record.name == METADATA_ROUND:
        scan.round = RoundMetadata.model_validate(metadata_json(record))


def _next_record(data: bytes, start: int) -> int | None:
    """The first offset from ``start`` where a chunk or one of our metadata records begins with
    a self-consistent layout (sizes that add up, a known compression, a known name)."""
    candidates = {op: data.find(bytes([op]), start) for op in (Opcode.CHUNK, Opcode.METADATA)}
    while True:
        live = {op: at for op, at in candidates.items() if at >= 0}
        if not live:
            return None
        op, at = min(live.items(), key=lambda item: item[1])
        if _plausible(data, at, op):
            return at
        candidates[op] = data.find(bytes([op]), at + 1)


def _plausible(data: bytes, at: int, opcode: int) -> bool:
    _, end = _record_bounds(data, at)
    if end > len(data):
        return False
    length = end - at - _RECORD_HEAD
    body = at + _RECORD_HEAD
    try:
        if opcode == Opcode.CHUNK:
            start_t, end_t, size, _crc, comp_len = struct.unpack_from("<QQQII", data, body)
            if comp_len > 4 or start_t > end_t or size > _MAX_CHUNK_BYTES:
                return False
            comp = data[body + 32 : body + 32 + comp_len]
            (records_len,) = struct.unpack_from("<Q", data, body + 32 + comp_len)
            return comp in _COMPRESSIONS and 32 + comp_len + 8 + records_len == length
        (name_len,) = struct.unpack_from("<I", data, body)
        name = data[body + 4 : body + 4 + name_len]
        (map_len,) = struct.unpack_from("<I", data, body + 4 + name_len)
        return name in _OUR_METADATA and 4 + name_len + 4 + map_len == length
    except struct.error:
        return False
