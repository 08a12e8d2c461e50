"""Shards in S3-compatible object storage: where each rig's go, and how a stored copy is checked.

Layout: ``s3://BUCKET/PREFIX/<rig id>/<shard name>``, one folder per rig, so a lab's robots
share one prefix and a dataset version can take every rig's shards from it. Each object is
uploaded whole (one PUT, so its ETag is the MD5 of its bytes on every S3-compatible server
without SSE-KMS) with ``Content-MD5`` and ``x-amz-checksum-sha256`` (the server refuses a body
that arrived damaged; servers that keep the SHA-256 report it back) and the file's sha256 as
user metadata (``x-amz-meta-sha256``): the project's own checksum of the shard,
which a reader compares with the bytes it gets.

The client is boto3's, with its standard credential chain (environment, ``~/.aws``, instance
roles) and endpoint settings (``AWS_ENDPOINT_URL`` or ``AWS_ENDPOINT_URL_S3`` for a MinIO, Ceph
or other S3-compatible server, or ``endpoint_url`` in the configuration). boto3 is the optional
``s3`` extra: without it, a clear error says how to install it.

Shared by the collector (upload) and the dataset package (read), which may not import each
other; nothing here imports the project's other packages.
"""

from __future__ import annotations

import base64
import hashlib
import re
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, field_validator

from schemas.errors import ConfigError
from schemas.shards import SHARD_SUFFIX

SHA256_METADATA = "sha256"  # x-amz-meta-sha256
_S3_URL = re.compile(r"^s3://(?P<bucket>[a-z0-9][a-z0-9.-]{1,61}[a-z0-9])(?:/(?P<prefix>.*))?$")
_RIG_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,62}$")
READ_CHUNK = 4 * 1024 * 1024


@dataclass(frozen=True)
class S3Location:
    bucket: str
    prefix: str  # no leading or trailing slash; may be empty

    @classmethod
    def parse(cls, url: str) -> S3Location:
        match = _S3_URL.match(url.strip())
        if match is None:
            raise ConfigError(f"{url!r} is not an S3 URL (s3://bucket/prefix)")
        prefix = (match.group("prefix") or "").strip("/")
        if any(part in ("", ".", "..") for part in prefix.split("/")) and prefix:
            raise ConfigError(f"{url!r}: the prefix has an empty, '.' or '..' part")
        return cls(match.group("bucket"), prefix)

    def key(self, *parts: str) -> str:
        return "/".join([p for p in (self.prefix, *parts) if p])

    def url(self, key: str | None = None) -> str:
        return f"s3://{self.bucket}/{key if key is not None else self.prefix}"


def is_s3_url(value: str) -> bool:
    return value.startswith("s3://")


class S3UploadConfig(BaseModel):
    """``[collector.upload]``: copy every finished shard to object storage in the background."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    url: str = Field(description="s3://bucket/prefix: the lab's shard store")
    rig_id: str = Field(description="this rig's folder under the prefix, e.g. ur5-lab-a")
    endpoint_url: str | None = Field(
        None, description="an S3-compatible server (default: AWS, or AWS_ENDPOINT_URL)"
    )
    region: str | None = Field(None, description="default: the AWS configuration's")
    retry_initial_s: float = Field(2.0, gt=0, description="first wait after a failed upload")
    retry_max_s: float = Field(300.0, gt=0, description="longest wait between attempts")
    drain_on_stop_s: float = Field(
        10.0,
        ge=0,
        description="on stop, keep uploading the backlog this long (the rest: next start)",
    )

    @field_validator("url")
    @classmethod
    def _url(cls, value: str) -> str:
        S3Location.parse(value)
        return value

    @field_validator("rig_id")
    @classmethod
    def _rig(cls, value: str) -> str:
        if not _RIG_ID.match(value):
            raise ValueError("a rig id is letters, digits, '_', '.' or '-' (at most 63)")
        return value


def s3_client(endpoint_url: str | None = None, region: str | None = None) -> Any:
    """A boto3 S3 client: standard credentials, bounded timeouts, few quick retries (the
    callers retry with their own backoff)."""
    try:
        import boto3
        from botocore.config import Config
    except ImportError:
        raise ConfigError(
            "the S3 shard store needs boto3, the s3 extra: .venv/bin/pip install -e '.[s3]'"
        ) from None
    config = Config(
        connect_timeout=5,
        read_timeout=60,
        retries={"max_attempts": 2, "mode": "standard"},
        # only the checksums we ask for: many S3-compatible servers refuse the newer defaults
        request_checksum_calculation="when_required",
        response_checksum_validation="when_required",
    )
    return boto3.client("s3", endpoint_url=endpoint_url, region_name=region, config=config)


@dataclass(frozen=True)
class FileDigests:
    size: int
    sha256: str  # hex
    md5: str  # hex


def file_digests(path: Path) -> FileDigests:
    sha, md5, size = hashlib.sha256(), hashlib.md5(usedforsecurity=False), 0
    with path.open("rb") as f:
        while block := f.read(READ_CHUNK):
            sha.update(block)
            md5.update(block)
            size += len(block)
    return FileDigests(size, sha.hexdigest(), md5.hexdigest())


def put_file(client: Any, bucket: str, key: str, path: Path, digests: FileDigests) -> None:
    """One PUT of the whole file, with Content-MD5, its SHA-256 checksum and its sha256 as
    metadata."""
    with path.open("rb") as body:
        client.put_object(
            Bucket=bucket,
            Key=key,
            Body=body,
            ContentLength=digests.size,
            ContentMD5=base64.b64encode(bytes.fromhex(digests.md5)).decode(),
            # servers that keep additional checksums (AWS, MinIO) check the body against it
            # and report it back: the stored copy is then checked even where the ETag is no MD5
            ChecksumSHA256=base64.b64encode(bytes.fromhex(digests.sha256)).decode(),
            Metadata={SHA256_METADATA: digests.sha256},
        )


def stored_problem(head: dict[str, Any], digests: FileDigests) -> str | None:
    """What is wrong with a stored object (a ``head_object`` answer) against the local file,
    or None: its size, its content checksum (the server's SHA-256 if it keeps one, else the
    single-PUT ETag, the MD5 of its bytes) and the sha256 it was uploaded with."""
    size = head.get("ContentLength")
    if size != digests.size:
        return f"{size} bytes stored, the shard has {digests.size}"
    server_sha = head.get("ChecksumSHA256")
    etag = str(head.get("ETag", "")).strip('"')
    if server_sha:
        if base64.b64decode(server_sha).hex() != digests.sha256:
            return "the server's SHA-256 of the stored bytes differs from the shard's"
    elif re.fullmatch(r"[0-9a-f]{32}", etag):
        if etag != digests.md5:
            return f"the stored bytes' MD5 (ETag {etag}) differs from the shard's {digests.md5}"
    else:
        return f"the server gives no checksum of the stored bytes (ETag {etag or 'none'})"
    uploaded = head.get("Metadata", {}).get(SHA256_METADATA)
    if uploaded is not None and uploaded != digests.sha256:
        return f"uploaded as sha256 {uploaded}, the shard's is {digests.sha256}"
    return None


def rig_shard_key(location: S3Location, key: str) -> tuple[str, str] | None:
    """(rig id, shard name) of a key ``PREFIX/<rig>/<name>.mcap``, or None for any other key."""
    relative = key[len(location.prefix) + 1 :] if location.prefix else key
    if location.prefix and not key.startswith(location.prefix + "/"):
        return None
    parts = PurePosixPath(relative).parts
    if len(parts) != 2 or not parts[1].endswith(SHARD_SUFFIX) or not _RIG_ID.match(parts[0]):
        return None
    return parts[0], parts[1]
