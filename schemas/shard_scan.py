"""A linear, torn-tail-tolerant read of one shard, shared by the collector and the dataset reader.

The indexed MCAP reader returns nothing from a file that was never finished; reading records in
file order returns every complete chunk and then fails on the torn one. This scan does the latter,
groups messages into samples by their ``sequence`` number and keeps only samples whose ``/sample``
commit record and all four data messages are present.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import Channel, Footer, Message, Metadata
from mcap.stream_reader import CRCValidationError, StreamReader

from schemas.shards import (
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
