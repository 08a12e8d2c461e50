"""Reading a zip split by ``zip -s`` (``NAME.z01``, ``NAME.z02``, ..., ``NAME.zip``) as one archive.

Info-ZIP cuts one zip stream into parts ("disks") at arbitrary bytes: the first part starts with
the spanning signature ``PK\\x07\\x08``, a member may run across parts, and every offset in the
central directory is relative to the start of the disk its record starts on, with that disk's
number beside it. The end records (and the ZIP64 ones, written for big archives or with
``zip -fz``) are in the last part and say how many disks there are.

Python's ``zipfile`` reads one seekable stream: it refuses a ZIP64 locator that counts several
disks and takes every offset as relative to the disk holding the central directory. So:

- :class:`JoinedParts` shows the parts, in disk order, as one seekable stream (each part a
  :class:`ByteSource`: a local file, or a remote file read through Range requests), with the
  ZIP64 locator's two disk fields shown as a single disk's: the only bytes it changes;
- :func:`open_split_zip` lets ``zipfile`` read the central directory through it, then moves each
  member's offset to the start of its own disk.

Everything else (the central directory and local headers, ZIP64 extra fields, decompression and
the CRC-32 check of every member) is ``zipfile``'s.
"""

from __future__ import annotations

import bisect
import io
import struct
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

_EOCD = struct.Struct("<4s4H2LH")  # end of central directory record
_EOCD_SIG = b"PK\x05\x06"
_LOCATOR = struct.Struct("<4sLQL")  # ZIP64 end of central directory locator
_LOCATOR_SIG = b"PK\x06\x07"
_EOCD64 = struct.Struct("<4sQ2H2L4Q")  # ZIP64 end of central directory record
_EOCD64_SIG = b"PK\x06\x06"
MAX_COMMENT = 0xFFFF
# what the end records can occupy at the end of the last part: record, comment, ZIP64 records
TAIL_BYTES = _EOCD.size + MAX_COMMENT + _LOCATOR.size + _EOCD64.size


class ByteSource(Protocol):
    """A file of known size that can be read at any offset."""

    @property
    def size(self) -> int: ...

    def read_at(self, offset: int, length: int) -> bytes: ...


class LocalPart:
    """A part on disk, as a :class:`ByteSource`."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._size = path.stat().st_size

    @property
    def size(self) -> int:
        return self._size

    def read_at(self, offset: int, length: int) -> bytes:
        with self.path.open("rb") as f:
            f.seek(offset)
            return f.read(length)


@dataclass(frozen=True)
class EndRecord:
    """What the last part's end records say about the split."""

    disks: int  # parts in all
    cd_disk: int  # the disk the central directory starts on
    locator_offset: int | None  # of the ZIP64 locator in the last part, if there is one
    eocd64_disk: int | None  # the disk holding the ZIP64 end record
    eocd64_offset: int | None  # ... relative to that disk


def read_end_record(last: ByteSource) -> EndRecord:
    """Parse the end records at the end of the last part (``NAME.zip``)."""
    start = max(0, last.size - TAIL_BYTES)
    tail = last.read_at(start, last.size - start)
    at = len(tail)
    while True:
        at = tail.rfind(_EOCD_SIG, 0, at)
        if at < 0:
            raise zipfile.BadZipFile("no end of central directory record: not a zip file")
        if at + _EOCD.size <= len(tail):
            fields = _EOCD.unpack_from(tail, at)
            if at + _EOCD.size + fields[7] == len(tail):  # the comment runs to the end
                break
    _, this_disk, cd_disk, _, _, _, _, _ = fields
    locator_at = at - _LOCATOR.size
    if locator_at >= 0 and tail[locator_at : locator_at + 4] == _LOCATOR_SIG:
        _, eocd64_disk, eocd64_offset, disks = _LOCATOR.unpack_from(tail, locator_at)
        if cd_disk == 0xFFFF:  # the real value is in the ZIP64 record, just before the locator
            record_at = locator_at - _EOCD64.size
            if record_at < 0 or tail[record_at : record_at + 4] != _EOCD64_SIG:
                raise zipfile.BadZipFile("the ZIP64 end record is not before its locator")
            cd_disk = _EOCD64.unpack_from(tail, record_at)[5]
        return EndRecord(disks, cd_disk, start + locator_at, eocd64_disk, eocd64_offset)
    return EndRecord(this_disk + 1, cd_disk, None, None, None)


def part_names(archive: str, disks: int) -> list[str]:
    """``zip -s``'s names of the parts, in disk order: ``NAME.z01`` ... then ``NAME.zip``."""
    stem = archive[: -len(".zip")] if archive.lower().endswith(".zip") else archive
    return [f"{stem}.z{disk + 1:02d}" for disk in range(disks - 1)] + [archive]


class JoinedParts(io.RawIOBase):
    """The parts of a split archive as one read-only, seekable stream."""

    def __init__(self, parts: Sequence[ByteSource], patches: dict[int, bytes] | None = None):
        super().__init__()
        self.parts = list(parts)
        self.starts = [0]
        for part in self.parts:
            self.starts.append(self.starts[-1] + part.size)
        self.size = self.starts[-1]
        self.patches = dict(patches or {})
        self._pos = 0

    def start_of(self, disk: int) -> int:
        return self.starts[disk]

    def pieces(self, start: int, end: int) -> list[tuple[int, int, int]]:
        """(disk, offset in that disk, length) covering [start, end) of the joined stream."""
        out = []
        position = start
        while position < end:
            disk = bisect.bisect_right(self.starts, position) - 1
            take = min(end, self.starts[disk + 1]) - position
            out.append((disk, position - self.starts[disk], take))
            position += take
        return out

    def read_at(self, offset: int, length: int) -> bytes:
        end = min(self.size, offset + length)
        data = bytearray()
        for disk, local, take in self.pieces(offset, end):
            data += self.parts[disk].read_at(local, take)
        for at, patch in self.patches.items():
            lo, hi = max(at, offset), min(at + len(patch), end)
            if lo < hi:
                data[lo - offset : hi - offset] = patch[lo - at : hi - at]
        return bytes(data)

    # -- io.RawIOBase ----------------------------------------------------------------------------

    def readable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def tell(self) -> int:
        return self._pos

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:
        base = {io.SEEK_SET: 0, io.SEEK_CUR: self._pos, io.SEEK_END: self.size}[whence]
        if base + offset < 0:
            raise OSError(f"seek to {base + offset}: before the start of the archive")
        self._pos = base + offset
        return self._pos

    def readinto(self, buffer: bytearray | memoryview) -> int:  # type: ignore[override]
        data = self.read_at(self._pos, len(buffer)) if self._pos < self.size else b""
        buffer[: len(data)] = data
        self._pos += len(data)
        return len(data)


def open_split_zip(parts: Sequence[ByteSource], end: EndRecord) -> zipfile.ZipFile:
    """A ``ZipFile`` over the parts (in disk order) whose members' offsets are right."""
    if len(parts) != end.disks:
        raise zipfile.BadZipFile(f"the archive has {end.disks} parts, {len(parts)} were given")
    joined = JoinedParts(parts)
    if end.locator_offset is not None and end.disks > 1:
        # zipfile refuses a locator that counts several disks; joined, there is one
        assert end.eocd64_disk is not None and end.eocd64_offset is not None
        absolute = joined.start_of(end.eocd64_disk) + end.eocd64_offset
        at = joined.start_of(end.disks - 1) + end.locator_offset + 4
        joined.patches[at] = struct.pack("<LQL", 0, absolute, 1)
    archive = zipfile.ZipFile(joined)
    # zipfile added the start of the central directory's disk to every offset; each member's
    # record is relative to the start of its own disk instead
    shift = joined.start_of(end.cd_disk)
    for info in archive.infolist():
        if not 0 <= info.volume < end.disks:
            raise zipfile.BadZipFile(f"{info.filename}: on disk {info.volume} of {end.disks}")
        info.header_offset += joined.start_of(info.volume) - shift
    if any(hasattr(info, "_end_offset") for info in archive.infolist()):
        # newer Pythons bound each member by the next member's offset (a zip-bomb check);
        # recompute those bounds from the corrected offsets, as zipfile does
        bound = archive.start_dir
        for info in sorted(archive.infolist(), key=lambda i: i.header_offset, reverse=True):
            info._end_offset = bound  # type: ignore[attr-defined]
            bound = info.header_offset
    return archive
