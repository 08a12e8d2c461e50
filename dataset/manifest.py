"""The dataset version manifest: which shards (by sha256), which splits, which statistics.

The id is a hash of exactly that content (format, shards, splits, statistics), so the same data
always gets the same id and an id can never point at other data: a reader or a client recomputes
it from the manifest it holds. ``created_unix`` and ``description`` are labels outside the hash.
"""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path, PurePosixPath
from typing import Literal

from pydantic import BaseModel, Field, field_validator

from dataset.errors import IntegrityError
from dataset.splits import Splits
from dataset.stats import Statistics

MANIFEST_FORMAT: Literal["ssvtp.dataset.v1"] = "ssvtp.dataset.v1"
MANIFEST_NAME = "manifest.json"
DATASETS_DIR = "datasets"
ID_LENGTH = 16
VERSION_ID = re.compile(rf"^[0-9a-f]{{{ID_LENGTH}}}$")
_HASHED = ("format", "shards", "splits", "statistics")


def check_relative_path(value: str) -> str:
    """A manifest path: relative, POSIX, no '..', no empty or hidden-dot components."""
    path = PurePosixPath(value)
    if (
        not value
        or "\\" in value
        or "\x00" in value
        or path.is_absolute()
        or any(part in ("", ".", "..") for part in value.split("/"))
    ):
        raise ValueError(f"not a safe relative path: {value!r}")
    return value


class ShardEntry(BaseModel):
    path: str = Field(description="relative to the data directory, POSIX separators")
    sha256: str
    bytes: int = Field(ge=0)
    samples: int = Field(ge=0)
    rounds: list[int]

    @field_validator("path")
    @classmethod
    def _safe(cls, value: str) -> str:
        return check_relative_path(value)

    @property
    def etag(self) -> str:
        return f'"{self.sha256}"'


class Manifest(BaseModel):
    format: Literal["ssvtp.dataset.v1"] = MANIFEST_FORMAT
    id: str
    created_unix: float
    description: str = ""
    source: Literal["collected", "imported", "mixed"]
    shards: list[ShardEntry]
    splits: Splits
    statistics: Statistics

    @property
    def samples(self) -> int:
        return sum(s.samples for s in self.shards)

    @property
    def total_bytes(self) -> int:
        return sum(s.bytes for s in self.shards)

    def shard(self, path: str) -> ShardEntry | None:
        return next((s for s in self.shards if s.path == path), None)

    def content_hash(self) -> str:
        return content_hash(self.model_dump(mode="json"))


def content_hash(document: dict[str, object]) -> str:
    content = {key: document[key] for key in _HASHED}
    text = json.dumps(content, sort_keys=True, separators=(",", ":"), ensure_ascii=True)
    return hashlib.sha256(text.encode()).hexdigest()


def version_id(document: dict[str, object]) -> str:
    return content_hash(document)[:ID_LENGTH]


def parse_manifest(data: bytes, where: str) -> Manifest:
    """Parse and check that the id matches the content (else: refused, never trusted)."""
    try:
        document = json.loads(data)
        manifest = Manifest.model_validate(document)
    except ValueError as err:
        raise IntegrityError(f"{where}: not a valid dataset manifest: {err}") from err
    expected = version_id(manifest.model_dump(mode="json"))
    if manifest.id != expected:
        raise IntegrityError(
            f"{where}: the manifest's id {manifest.id} does not match its content ({expected})"
        )
    return manifest


def manifest_bytes(manifest: Manifest) -> bytes:
    return (manifest.model_dump_json(indent=2) + "\n").encode()


def sha256_file(path: Path) -> str:
    with path.open("rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()
