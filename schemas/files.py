"""Durable file writes shared by shards, dataset manifests and checkpoints."""

from __future__ import annotations

import os
import secrets
import tempfile
from pathlib import Path

from schemas.errors import StorageError


def fsync_dir(directory: Path) -> None:
    """Make a rename or a new file in ``directory`` durable."""
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write beside the target, fsync, rename over it, fsync the directory.

    Readers see the old content or the new, never a torn file; the temporary name is unique per
    process and call, so concurrent writers never share one.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        with tmp.open("xb") as stream:
            stream.write(data)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    fsync_dir(path.parent)


def require_writable_dir(directory: Path, what: str) -> None:
    """Make ``directory`` if needed and prove a file can be created in it, or raise
    :class:`StorageError` saying why (a read-only file system, missing permission)."""
    try:
        directory.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=directory, prefix=".write-check-")
        os.close(fd)
        os.unlink(probe)
    except OSError as err:
        raise StorageError(
            f"{what} {directory} is not writable ({err.strerror or err}); give a directory "
            "this user can write to"
        ) from None
