"""Errors raised on purpose by :mod:`dataset`; each message says what is wrong and where."""

from __future__ import annotations

from schemas.errors import SsvtpError


class DatasetError(SsvtpError):
    """Root of every dataset error."""


class ShardReadError(DatasetError):
    """A shard cannot be read (corrupt, truncated, not an MCAP shard)."""


class VersionNotFoundError(DatasetError):
    """No dataset version with that id (or no source at that path)."""


class IntegrityError(DatasetError):
    """A file does not match its manifest (sha256, size, sample count) or a CRC failed."""


class LayoutError(DatasetError):
    """A folder in the public SSVTP/TVL layout is incomplete or inconsistent."""


class DownloadError(DatasetError):
    """A download failed for a reason other than integrity (HTTP error, server gone).

    ``retryable``: a transient failure (a 503, a connection that ended early) worth retrying."""

    def __init__(self, message: str, *, retryable: bool = False) -> None:
        super().__init__(message)
        self.retryable = retryable
