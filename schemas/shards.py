"""The MCAP shard format: the contract between the collector, the dataset reader and any MCAP tool.

A shard holds, per sample, five messages that share the MCAP ``sequence`` number (the sample's
index in the shard): the camera image and pose, the tactile image and pose (Foxglove's
``foxglove.RawImage`` and ``foxglove.PoseInFrame`` protobuf schemas, so Foxglove opens a shard as it
is) and, written last, the ``/sample`` JSON record. The ``/sample`` record is the commit marker: a
sample without it is incomplete and ignored. A grid point given up after its retry gets a
``/skip`` record instead, so resume never visits it again. Rig and round metadata travel as MCAP
metadata records whose single key ``json`` holds the JSON of :class:`RigMetadata` /
:class:`RoundMetadata`; a finished shard also carries :class:`ShardContents`.

Files: ``shards/r{round:04d}_p{part:03d}.mcap`` when finished (immutable, indexed), and
``... .mcap.inprogress`` while being written; an ``.inprogress`` file found at start-up is
repaired. A file that cannot be repaired or read is moved, never deleted, into
``shards/quarantine/``. The writer is :mod:`schemas.shard_writer`, the repair
:mod:`collector.shards`.

Channels are registered in the order of :data:`CHANNEL_TOPICS`, so their ids are 1, 2, ...: a
damaged shard whose Channel records were lost can still be read.
"""

from __future__ import annotations

import re
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from schemas.geometry import Pose
from schemas.sim import SceneConfig

FORMAT_VERSION = 1
SHARD_SUFFIX = ".mcap"
INPROGRESS_SUFFIX = ".mcap.inprogress"
SHARD_DIR = "shards"
QUARANTINE_DIR = "quarantine"  # inside SHARD_DIR: damaged files, moved aside, never deleted

TOPIC_CAMERA_IMAGE = "/camera/image"
TOPIC_CAMERA_POSE = "/camera/pose"
TOPIC_TACTILE_IMAGE = "/tactile/image"
TOPIC_TACTILE_POSE = "/tactile/pose"
TOPIC_TACTILE_BACKGROUND = "/tactile/background"
TOPIC_SAMPLE = "/sample"
TOPIC_SKIP = "/skip"

SAMPLE_TOPICS = (TOPIC_CAMERA_IMAGE, TOPIC_CAMERA_POSE, TOPIC_TACTILE_IMAGE, TOPIC_TACTILE_POSE)
# Registration order of the channels (ids 1..7); the first five carry protobuf, the rest JSON.
CHANNEL_TOPICS = (*SAMPLE_TOPICS, TOPIC_TACTILE_BACKGROUND, TOPIC_SAMPLE, TOPIC_SKIP)

METADATA_RIG = "ssvtp.rig"
METADATA_ROUND = "ssvtp.round"
METADATA_CONTENTS = "ssvtp.contents"

FRAME_WORKSPACE = "workspace"
FRAME_CAMERA = "camera"
FRAME_TACTILE = "tactile"


_SHARD_NAME = re.compile(r"^r(\d{4,})_p(\d{3,})(?:\.mcap|\.mcap\.inprogress)$")


def shard_name(round_index: int, part: int) -> str:
    return f"r{round_index:04d}_p{part:03d}"


def parse_shard_name(file_name: str) -> tuple[int, int] | None:
    """(round, part) of ``r{round}_p{part}.mcap`` (or ``.mcap.inprogress``); None otherwise."""
    match = _SHARD_NAME.match(file_name)
    return (int(match[1]), int(match[2])) if match else None


class QualityFlags(BaseModel):
    force_ok: bool
    aligned: bool | None = Field(description="None where the rig has no ground truth")
    fresh_frames: bool
    attempts: int = Field(ge=1)
    alignment_error_m: float | None = None


class SampleRecord(BaseModel):
    """Per-sample metadata on the ``/sample`` channel (JSON schema in the file)."""

    model_config = ConfigDict(extra="forbid")

    sample_id: str = Field(description="'{round}-{grid_index}', unique across the dataset")
    round: int
    shard_sequence: int
    grid_index: int
    grid_row: int
    grid_col: int
    surface: str = Field(description="the operator's (or the sim's) description of the surface")
    planned: Pose = Field(description="the grid point before jitter (camera pose, z=hover)")
    jitter_xy_m: tuple[float, float]
    jitter_yaw_rad: float
    camera_pose: Pose
    tactile_pose: Pose = Field(description="tactile pose at the stamp's bottom")
    contact_force_n: float
    camera_timestamp_ns: int
    tactile_timestamp_ns: int
    camera_mm_per_px: float
    tactile_mm_per_px: float
    camera_serial: str
    tactile_serial: str
    quality: QualityFlags
    # Added for imported data (the public SSVTP/TVL release); the defaults describe collected
    # samples, so shards written before these fields existed read unchanged.
    source: Literal["collected", "imported"] = Field(
        "collected", description="'imported': converted from another dataset (see origin)"
    )
    poses_known: bool = Field(
        True,
        description="False for imported samples: their pose, jitter, force and timestamp "
        "fields are zero placeholders, not measurements",
    )
    caption: str = Field("", description="free-text caption (the public layout's column)")
    origin: str | None = Field(None, description="where an imported sample came from")

    @property
    def measured(self) -> bool:
        """Whether the poses, jitter, force and timestamps are the rig's measurements (a
        collected sample), not an import's placeholders."""
        return self.poses_known and self.source == "collected"


class SkipRecord(BaseModel):
    """A grid point given up after its retry: it is never visited again in its round."""

    model_config = ConfigDict(extra="forbid")

    round: int
    grid_index: int
    reason: str
    timestamp_ns: int


class RigMetadata(BaseModel):
    """The ``ssvtp.rig`` metadata record: what produced the shard."""

    format_version: int = FORMAT_VERSION
    software_version: str
    rig: str = Field(description="arm/camera/tactile backend names, e.g. 'sim/sim/sim'")
    clock: Literal["sim", "unix"]
    mount_offset_m: tuple[float, float, float] = Field(description="calibrated camera->tactile")
    stamp_force_n: float
    grid_spacing_m: float
    grid_jitter_m: float
    grid_yaw_max_rad: float
    tactile_shape: tuple[int, int, int] = (320, 240, 3)
    camera_shape: tuple[int, int]
    sim_scene: SceneConfig | None = Field(
        None,
        description="the sim rig's scene (preset, object rates; each round's seed is in its "
        "round record): with it the ground truth of every round can be rebuilt",
    )


class RoundMetadata(BaseModel):
    """The ``ssvtp.round`` metadata record: which round, which surface, which grid."""

    round: int
    seed: int
    surface: str
    grid_points: int
    started_unix: float
    region: tuple[float, float, float, float]
    note: str | None = Field(
        None,
        description="set when a repair rebuilt this record because the shard's own was damaged "
        "(then seed, grid and region come from the configuration, surface from the samples)",
    )


class ShardContents(BaseModel):
    """The ``ssvtp.contents`` record written when a shard is finished: what it holds.

    It lets resume read a finished shard's summary instead of decompressing every chunk; it is
    derived from the samples in the same file, so the shard stays the single source of truth.
    """

    round: int
    sample_ids: list[str]
    grid_indices: list[int]
    skipped: list[int]
