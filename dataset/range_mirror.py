"""A remote file read through HTTP Range requests into a sparse local copy that survives a kill.

:class:`RemoteFile` answers ``read_at(offset, length)`` from a local file of the remote size
(sparse: only what was fetched takes disk space), fetching the byte ranges it does not hold yet.
Which ranges it holds is in a journal beside it (``<file>.ranges.json``), rewritten atomically
after the fetched bytes are fsynced: at most every ``JOURNAL_EVERY_BYTES`` or
``JOURNAL_EVERY_S``, and when a fetch ends. A run killed at any instant therefore loses at most
the bytes since the last journal entry, and the next run asks only for the rest. A dropped
connection is retried from the byte it stopped at, with backoff; ``retries`` attempts in a row
that bring no new byte give up (run again to resume).

The journal names the URL's identity (size and ETag): a copy of another file is started over.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from pathlib import Path

import httpx

from dataset.errors import DownloadError
from schemas.files import atomic_write_bytes

JOURNAL_SUFFIX = ".ranges.json"
JOURNAL_EVERY_BYTES = 4 * 1024 * 1024
JOURNAL_EVERY_S = 0.5

Interval = tuple[int, int]  # [start, end)


def add_interval(intervals: list[Interval], new: Interval) -> list[Interval]:
    """``intervals`` (sorted, disjoint) with ``new`` merged in."""
    start, end = new
    if start >= end:
        return intervals
    out: list[Interval] = []
    for lo, hi in intervals:
        if hi < start or lo > end:
            out.append((lo, hi))
        else:
            start, end = min(start, lo), max(end, hi)
    out.append((start, end))
    return sorted(out)


def remove_interval(intervals: list[Interval], gone: Interval) -> list[Interval]:
    start, end = gone
    out: list[Interval] = []
    for lo, hi in intervals:
        if lo < start:
            out.append((lo, min(hi, start)))
        if hi > end:
            out.append((max(lo, end), hi))
    return out


def missing(intervals: list[Interval], start: int, end: int) -> list[Interval]:
    """The parts of [start, end) that ``intervals`` do not cover."""
    gaps: list[Interval] = []
    position = start
    for lo, hi in intervals:
        if hi <= position:
            continue
        if lo >= end:
            break
        if lo > position:
            gaps.append((position, lo))
        position = max(position, hi)
    if position < end:
        gaps.append((position, end))
    return gaps


def covered(intervals: list[Interval]) -> int:
    return sum(hi - lo for lo, hi in intervals)


class RemoteFile:
    """One remote file (``url``, ``size`` bytes) mirrored sparsely at ``path``."""

    def __init__(
        self,
        client: httpx.Client,
        url: str,
        size: int,
        path: Path,
        *,
        identity: str = "",
        name: str | None = None,
        retries: int = 5,
        backoff_s: float = 0.5,
        on_bytes: Callable[[int], None] | None = None,
    ) -> None:
        self.client, self.url, self._size, self.path = client, url, size, path
        self.name = name or path.name
        self.identity = f"{size}:{identity}"
        self.retries, self.backoff_s = retries, backoff_s
        self.on_bytes = on_bytes
        self.fetched_bytes = 0  # over the network, by this object
        self.retried = 0  # fetches resumed after a dropped connection or an error
        self.journal = path.with_name(path.name + JOURNAL_SUFFIX)
        path.parent.mkdir(parents=True, exist_ok=True)
        self.have: list[Interval] = self._load_journal()
        self.had_at_start = covered(self.have)
        self._fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        if os.fstat(self._fd).st_size != size:
            os.ftruncate(self._fd, size)

    @property
    def size(self) -> int:
        return self._size

    def _load_journal(self) -> list[Interval]:
        try:
            saved = json.loads(self.journal.read_text())
        except (OSError, ValueError):
            saved = None
        if not isinstance(saved, dict) or saved.get("identity") != self.identity:
            self.path.unlink(missing_ok=True)  # another file, or no journal: nothing is trusted
            return []
        return [(int(lo), int(hi)) for lo, hi in saved.get("have", [])]

    def _commit(self) -> None:
        os.fsync(self._fd)
        document = {"url": self.url, "identity": self.identity, "have": self.have}
        atomic_write_bytes(self.journal, json.dumps(document).encode())

    def ensure(self, start: int, end: int) -> None:
        """Fetch whatever of [start, end) is not here yet."""
        for gap in missing(self.have, max(0, start), min(end, self._size)):
            self._fetch(*gap)

    def read_at(self, offset: int, length: int) -> bytes:
        end = min(self._size, offset + length)
        self.ensure(offset, end)
        return os.pread(self._fd, end - offset, offset)

    def forget(self, start: int, end: int) -> None:
        """Drop [start, end) (bytes found bad), so that the next run fetches them again."""
        self.have = remove_interval(self.have, (start, end))
        self._commit()

    def _fetch(self, start: int, end: int) -> None:
        idle_attempts = 0
        while gaps := missing(self.have, start, end):
            held = covered(self.have)
            try:
                self._stream(*gaps[0])
            except (httpx.TransportError, DownloadError) as err:
                if isinstance(err, DownloadError) and not err.retryable:
                    raise
                # what arrived before the error is journaled: the retry asks for the rest
                idle_attempts = idle_attempts + 1 if covered(self.have) == held else 0
                if idle_attempts > self.retries:
                    raise DownloadError(
                        f"{self.url}: failed {idle_attempts} times in a row ({err}); what "
                        "was fetched is kept: run the same command again to resume"
                    ) from None
                self.retried += 1
                time.sleep(min(30.0, self.backoff_s * 2 ** max(0, idle_attempts - 1)))

    def _stream(self, start: int, end: int) -> None:
        """One Range request for [start, end); what arrives is journaled, even on an error."""
        position = start
        committed_at = time.monotonic()
        uncommitted = 0
        headers = {"Range": f"bytes={start}-{end - 1}", "Accept-Encoding": "identity"}
        try:
            with self.client.stream("GET", self.url, headers=headers) as response:
                check_range_response(response, self.url, start, end, self._size)
                for piece in response.iter_raw():  # as it arrives: a chunker would lose its tail
                    piece = piece[: end - position]
                    os.pwrite(self._fd, piece, position)
                    self.have = add_interval(self.have, (position, position + len(piece)))
                    position += len(piece)
                    uncommitted += len(piece)
                    self.fetched_bytes += len(piece)
                    if self.on_bytes is not None:
                        self.on_bytes(len(piece))
                    now = time.monotonic()
                    if uncommitted >= JOURNAL_EVERY_BYTES or now - committed_at >= JOURNAL_EVERY_S:
                        self._commit()
                        committed_at, uncommitted = now, 0
                    if position >= end:
                        break
        finally:
            if uncommitted:
                self._commit()
        if position < end:
            raise DownloadError(f"{self.url}: the connection ended early", retryable=True)

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1

    def remove(self) -> None:
        """Delete the local copy and its journal."""
        self.close()
        self.path.unlink(missing_ok=True)
        self.journal.unlink(missing_ok=True)


def check_range_response(
    response: httpx.Response, url: str, start: int, end: int, size: int
) -> None:
    """A 206 for exactly the bytes asked, of a file of the expected size; else a clear error."""
    if response.status_code == 206:
        expected = f"bytes {start}-{end - 1}/{size}"
        got = response.headers.get("Content-Range", "")
        if got.replace(" ", "") != expected.replace(" ", ""):
            raise DownloadError(
                f"{url}: asked for {expected}, the server sent {got or 'no Content-Range'}"
            )
        return
    if response.status_code in (401, 403):
        raise DownloadError(
            f"{url}: HTTP {response.status_code}: access refused; for a gated or private "
            "repository set HF_TOKEN (or log in with `hf auth login`)"
        )
    if response.status_code == 404:
        raise DownloadError(f"{url}: not found (HTTP 404)")
    if response.status_code == 200:
        raise DownloadError(
            f"{url}: the server ignored the Range request (HTTP 200); only servers that answer "
            "Range requests can be read member by member"
        )
    if response.status_code in (429, 500, 502, 503, 504):
        raise DownloadError(f"{url}: HTTP {response.status_code}", retryable=True)
    raise DownloadError(f"{url}: HTTP {response.status_code}")
