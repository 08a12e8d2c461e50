"""Collector configuration and the status, prompt and event models it publishes over HTTP."""

from __future__ import annotations

import math
from enum import StrEnum
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, model_validator

from schemas.object_store import S3UploadConfig


class GridConfig(BaseModel):
    """The paper's jittered grid: 2 cm pitch, +-1 cm jitter, 0-45 degrees of yaw per point."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    spacing_m: float = Field(0.02, gt=0.001, le=0.2)
    jitter_m: float = Field(0.01, ge=0, le=0.05, description="uniform +- jitter in x and y")
    yaw_max_rad: float = Field(math.radians(45.0), ge=0, le=math.pi)
    margin_m: float = Field(
        0.025, ge=0, description="keep points this far inside the region (camera window half-side)"
    )
    region: tuple[float, float, float, float] = Field(
        (0.0, 0.5, 0.0, 0.5),
        description="x_min, x_max, y_min, y_max of the gridded area (the surface), metres",
    )

    @model_validator(mode="after")
    def _region_ordered(self) -> GridConfig:
        x0, x1, y0, y1 = self.region
        if x0 >= x1 or y0 >= y1:
            raise ValueError("grid region must be given as x_min < x_max, y_min < y_max")
        if min(x1 - x0, y1 - y0) <= 2 * self.margin_m:
            raise ValueError("grid region is too small for its margin")
        return self


class HttpConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    host: str = Field("127.0.0.1", description="bind address; loopback unless told otherwise")
    port: int = Field(8765, ge=0, le=65535, description="0 picks a free port")
    webhook_url: str | None = Field(
        None, description="POSTed a JSON message on every prompt and fault (e.g. a chat webhook)"
    )
    allowed_hosts: tuple[str, ...] = Field(
        (),
        description="host names the server answers to besides IP addresses and localhost "
        "(e.g. 'rig.lab.example'); others get 400, which stops DNS rebinding. '*' allows any",
    )


class CollectorConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    data_dir: Path = Field(Path("data"), description="shards, token and state live here")
    target_pairs: int = Field(4500, ge=1)
    seed: int = Field(0, ge=0, description="seeds every round's grid and the sim's surfaces")
    auto_reset: bool = Field(False, description="the rig lays out a new surface itself (sim)")
    samples_per_shard: int = Field(100, ge=1, le=10_000)
    min_free_bytes: int = Field(
        512 * 1024**2, ge=0, description="fault before the disk holding data_dir is this full"
    )
    alignment_tolerance_m: float = Field(
        0.0005,
        gt=0,
        description="camera centre to tactile centre, checked where ground truth exists",
    )
    max_consecutive_skips: int = Field(
        5, ge=1, description="fault when this many points in a row are skipped (a rig problem)"
    )
    background_frames: int = Field(8, ge=1, description="no-contact frames averaged per round")
    stop_timeout_s: float = Field(20.0, gt=0, description="bound on finishing after SIGTERM")
    grid: GridConfig = Field(default_factory=GridConfig)
    http: HttpConfig = Field(default_factory=HttpConfig)
    upload: S3UploadConfig | None = Field(
        None, description="copy each finished shard to S3-compatible storage (the s3 extra)"
    )


class CollectorState(StrEnum):
    STARTING = "starting"
    COLLECTING = "collecting"
    AWAITING_RESET = "awaiting_reset"
    PAUSED = "paused"
    FAULTED = "faulted"
    STOPPING = "stopping"
    DONE = "done"


class PromptKind(StrEnum):
    RESET_SURFACE = "reset_surface"
    FAULT = "fault"


class Prompt(BaseModel):
    """Something the operator must do before collection goes on."""

    id: str
    kind: PromptKind
    title: str
    message: str
    steps: list[str] = Field(default_factory=list, description="what to do, in order")
    needs_description: bool = False
    fault_code: str | None = None
    created_unix: float


class PromptConfirmation(BaseModel):
    """The operator's answer to a prompt (request body)."""

    model_config = ConfigDict(extra="forbid")

    description: str | None = Field(
        None,
        min_length=3,
        max_length=2000,
        description="what is on the new surface (required for a surface reset)",
    )
    objects: int | None = Field(None, ge=1, le=100, description="how many objects were laid out")


class RoundProgress(BaseModel):
    index: int
    seed: int
    points_total: int
    points_done: int
    points_skipped: int
    description: str


class UploadStatus(BaseModel):
    """The shard upload's backlog, for the operator page."""

    target: str = Field(description="s3://bucket/prefix/<rig id>/")
    state: str = Field(description="idle, uploading, retrying or stopped")
    pending: int = Field(description="finished shards not yet stored and checked")
    pending_bytes: int
    uploaded: int = Field(description="shards stored and checked (all runs)")
    last_uploaded: str | None = None
    last_error: str | None = None
    retry_unix: float | None = Field(None, description="when the next attempt is due")


class CollectorStatus(BaseModel):
    """A snapshot of the daemon, cheap to copy; served at ``/api/v1/collector/status``."""

    state: CollectorState
    rig: str
    clock: str = Field(description="'sim' or 'unix': what sample timestamps count")
    acknowledged: int = Field(description="samples written, flushed and fsynced")
    target: int
    skipped: int
    rate_per_min: float | None = Field(None, description="acknowledged samples per wall minute")
    eta_s: float | None = None
    round: RoundProgress | None = None
    prompt: Prompt | None = None
    shards: int
    latest_sample_id: str | None = None
    upload: UploadStatus | None = None
    started_unix: float
    updated_unix: float


class CollectorEvent(BaseModel):
    """One line of the event log (also streamed as server-sent events)."""

    seq: int
    unix: float
    kind: str = Field(description="state, sample, skip, round, prompt, fault, info")
    message: str
    data: dict[str, Any] = Field(default_factory=dict)
