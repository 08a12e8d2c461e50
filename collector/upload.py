"""Copying each finished shard to S3-compatible storage, in a thread of its own.

The collector hands over a shard once :meth:`ShardWriter.finish` has fsynced and renamed it
(``submit`` only queues it: the loop never waits on the network). The uploader thread takes the
backlog in order: one PUT of the whole file (:func:`schemas.object_store.put_file`), then a HEAD
of the stored object whose size and checksum must match the local file
(:func:`schemas.object_store.stored_problem`); only then is the shard recorded as uploaded, in
``DATA/uploads.json`` (name, sha256, size, object URL), rewritten atomically. Any failure (the
server down, a refused request, a stored copy that does not match) waits and tries again, the
wait doubling from ``retry_initial_s`` to ``retry_max_s``; the backlog is kept in memory and
rebuilt at each start from the finished shards the record does not list, so a restart or a
long outage loses nothing. Local shards are only ever read: never rewritten, never deleted.

The backlog, the last error and the next attempt are published on the status board for the
operator page; every upload and failure is an ``upload`` event.
"""

from __future__ import annotations

import contextlib
import json
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

from collector.board import StatusBoard
from schemas.collector import UploadStatus
from schemas.files import atomic_write_bytes
from schemas.object_store import (
    FileDigests,
    S3Location,
    S3UploadConfig,
    file_digests,
    put_file,
    s3_client,
    stored_problem,
)
from schemas.shards import SHARD_SUFFIX

LEDGER_NAME = "uploads.json"
MCAP_MAGIC = b"\x89MCAP0\r\n"


def is_finished_shard(path: Path) -> bool:
    """A finished shard's name, and the MCAP magic that a finished file ends with."""
    if not path.name.endswith(SHARD_SUFFIX) or not path.is_file():
        return False
    with path.open("rb") as f:
        f.seek(0, 2)
        if f.tell() < 2 * len(MCAP_MAGIC):
            return False
        f.seek(-len(MCAP_MAGIC), 2)
        return f.read() == MCAP_MAGIC


class ShardUploader:
    def __init__(
        self,
        config: S3UploadConfig,
        data_dir: Path,
        shard_dir: Path,
        board: StatusBoard,
        client_factory: Callable[[], Any] | None = None,
    ) -> None:
        self.config = config
        self.location = S3Location.parse(config.url)
        self.shard_dir = shard_dir
        self.board = board
        self.ledger_path = data_dir / LEDGER_NAME
        self._client_factory = client_factory or (
            lambda: s3_client(config.endpoint_url, config.region)
        )
        self._client: Any = None
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._deadline: float | None = None  # set by stop(): drain until then
        self._pending: deque[Path] = deque()
        self._ledger: dict[str, dict[str, Any]] = self._load_ledger()
        self._thread: threading.Thread | None = None
        self._status = UploadStatus(
            target=self.location.url(self.location.key(config.rig_id)) + "/",
            state="idle",
            pending=0,
            pending_bytes=0,
            uploaded=len(self._ledger),
        )

    # --- called from the collector loop: never blocks on the network --------------------------

    def start(self) -> None:
        """Queue every finished shard not yet uploaded to this target, then run the thread."""
        self._client = self._client_factory()  # no network yet; a missing boto3 fails here
        for path in sorted(self.shard_dir.glob(f"*{SHARD_SUFFIX}")):
            if self._entry_key(path.name) not in self._ledger:
                self.submit(path)
        self._publish()
        self._thread = threading.Thread(target=self._run, name="shard-upload", daemon=True)
        self._thread.start()

    def submit(self, path: Path) -> None:
        with self._lock:
            if path not in self._pending:
                self._pending.append(path)
        self._publish()
        self._wake.set()

    def stop(self, drain_s: float) -> None:
        """Let the backlog drain for up to ``drain_s``, then stop; what is left goes next start."""
        self._deadline = time.monotonic() + drain_s
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(drain_s + 30.0)  # an upload in flight is bounded by its timeouts
        self._set(state="stopped", retry_unix=None)

    @property
    def pending(self) -> int:
        with self._lock:
            return len(self._pending)

    # --- the thread -----------------------------------------------------------------------------

    def _run(self) -> None:
        self._check_stored()
        failures = 0
        while True:
            with self._lock:
                path = self._pending[0] if self._pending else None
            if path is None:
                if self._stop.is_set():
                    return
                self._set(state="idle", retry_unix=None)
                self._wake.wait(1.0)
                self._wake.clear()
                continue
            if self._stop.is_set() and self._past_deadline():
                return
            try:
                self._set(state="uploading")
                self._upload(path)
            except Exception as err:  # boto3/botocore errors, OSError, a mismatch: retry
                failures += 1
                delay = min(
                    self.config.retry_max_s, self.config.retry_initial_s * 2 ** (failures - 1)
                )
                message = f"upload of {path.name} failed ({_short(err)}); retrying in {delay:g} s"
                self.board.event("upload", message, shard=path.name)
                self._set(state="retrying", last_error=message, retry_unix=time.time() + delay)
                self._client = None  # a fresh connection pool after an outage
                self._sleep(delay)
                continue
            failures = 0
            with self._lock:
                self._pending.popleft()
            self._set(state="uploading", last_error=None, retry_unix=None, last_uploaded=path.name)

    def _check_stored(self) -> None:
        """The objects this rig stored before: still there and intact? A missing or damaged
        one goes back into the backlog (from the local shard, which is the original)."""
        with self._lock:
            entries = list(self._ledger.items())
        for entry_key, entry in entries:
            path = self.shard_dir / entry["shard"]
            if not path.is_file() or "md5" not in entry:
                continue
            digests = FileDigests(entry["bytes"], entry["sha256"], entry["md5"])
            key = self.location.key(self.config.rig_id, path.name)
            try:
                head = self._client.head_object(
                    Bucket=self.location.bucket, Key=key, ChecksumMode="ENABLED"
                )
                problem = stored_problem(head, digests)
            except Exception as err:
                if _is_missing(err):
                    problem = "the object is gone"
                else:  # unreachable now: the check is repeated at the next start
                    return
            if problem is not None:
                self.board.event(
                    "upload",
                    f"stored copy of {path.name} is bad ({problem}); uploading it again",
                    shard=path.name,
                )
                with self._lock:
                    self._ledger.pop(entry_key, None)
                self.submit(path)

    def _past_deadline(self) -> bool:
        return self._deadline is not None and time.monotonic() >= self._deadline

    def _sleep(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            if self._stop.is_set():
                if self._past_deadline():
                    return
                assert self._deadline is not None
                left = min(left, self._deadline - time.monotonic())
            self._stop.wait(max(0.0, min(left, 1.0)))
            if self._stop.is_set() and self._past_deadline():
                return

    def _upload(self, path: Path) -> None:
        if not is_finished_shard(path):
            raise RuntimeError(f"{path.name} is not a finished shard")
        digests = file_digests(path)
        key = self.location.key(self.config.rig_id, path.name)
        if self._client is None:
            self._client = self._client_factory()
        client = self._client
        put_file(client, self.location.bucket, key, path, digests)
        head = client.head_object(Bucket=self.location.bucket, Key=key, ChecksumMode="ENABLED")
        problem = stored_problem(head, digests)
        if problem is not None:
            raise RuntimeError(f"the stored copy does not match: {problem}")
        with self._lock:
            self._ledger[self._entry_key(path.name)] = {
                "shard": path.name,
                "url": self.location.url(key),
                "sha256": digests.sha256,
                "md5": digests.md5,
                "bytes": digests.size,
                "uploaded_unix": time.time(),
            }
            document = json.dumps(self._ledger, indent=1, sort_keys=True).encode()
        atomic_write_bytes(self.ledger_path, document)
        self.board.event(
            "upload", f"shard {path.name} stored at {self.location.url(key)}", shard=path.name
        )

    # --- the record and the status ---------------------------------------------------------------

    def _entry_key(self, name: str) -> str:
        return self.location.url(self.location.key(self.config.rig_id, name))

    def _load_ledger(self) -> dict[str, dict[str, Any]]:
        try:
            loaded = json.loads(self.ledger_path.read_text())
        except FileNotFoundError:
            return {}
        except ValueError:
            return {}  # unreadable: everything is uploaded (and checked) again, nothing lost
        return loaded if isinstance(loaded, dict) else {}

    def _set(self, **changes: Any) -> None:
        with self._lock:
            self._status = self._status.model_copy(update=changes)
        self._publish()

    def _publish(self) -> None:
        with self._lock:
            pending = list(self._pending)
            uploaded = len(self._ledger)
        size = 0
        for path in pending:
            with contextlib.suppress(OSError):  # a file gone since: counted as nothing
                size += path.stat().st_size
        status = self._status.model_copy(
            update={"pending": len(pending), "pending_bytes": size, "uploaded": uploaded}
        )
        self.board.publish(upload=status)


def _is_missing(err: Exception) -> bool:
    response = getattr(err, "response", None)
    code = response.get("Error", {}).get("Code") if isinstance(response, dict) else None
    return code in ("404", "NoSuchKey", "NotFound")


def _short(err: Exception) -> str:
    text = str(err).strip().splitlines()
    return f"{type(err).__name__}: {text[0]}" if text else type(err).__name__
