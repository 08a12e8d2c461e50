"""Writing a finished shard in one go (imports), with the shared writer of the shard format.

The collector's writer acknowledges each sample with an fsync because a robot is at stake; an
import can simply be redone, so it uses the same :class:`~schemas.shard_writer.ShardWriter`
without the per-sample fsync and renames once the summary is written.
tests/dataset/test_public_layout.py checks that an imported shard declares exactly the channels
and schemas of a collected one.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np
import numpy.typing as npt

from schemas.shard_writer import ShardWriter, sample_payloads
from schemas.shards import RigMetadata, RoundMetadata, SampleRecord

Pair = tuple[SampleRecord, npt.NDArray[np.uint8], npt.NDArray[np.uint8]]


def write_shard(
    path: Path, rig: RigMetadata, round_meta: RoundMetadata, samples: Iterable[Pair]
) -> int:
    """Write a finished, indexed shard at ``path`` (atomically); returns the sample count."""
    writer = ShardWriter(path, durable=False)
    writer.start(rig, round_meta)
    for record, camera, tactile in samples:
        writer.write_sample(record, sample_payloads(record, camera, tactile))
    writer.finish()
    return writer.samples
