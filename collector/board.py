"""The thread-safe meeting point of the collector loop and the HTTP server.

The loop publishes snapshots and events here and takes operator commands from here; the server
only reads snapshots and queues commands. Neither ever waits on the other: publishing copies a
small model under a lock, and commands travel through a queue the loop drains between steps.
"""

from __future__ import annotations

import queue
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from schemas.collector import CollectorEvent, CollectorStatus, PromptConfirmation

CommandName = Literal["confirm", "pause", "resume", "stop"]


@dataclass(frozen=True)
class Command:
    name: CommandName
    prompt_id: str | None = None
    confirmation: PromptConfirmation | None = None


@dataclass(frozen=True)
class Coverage:
    """The current round's grid, for the coverage image: camera centres and what became of them."""

    region: tuple[float, float, float, float]
    points_xy: npt.NDArray[np.float64]  # (N, 2) jittered camera centres
    done: frozenset[int]
    skipped: frozenset[int]
    current: int | None = None


@dataclass
class Thumbnails:
    camera: npt.NDArray[np.uint8] | None = None
    tactile: npt.NDArray[np.uint8] | None = None
    sample_id: str | None = None


@dataclass
class StatusBoard:
    """Latest status, recent events, latest images, the coverage of the round, pending commands."""

    status: CollectorStatus
    max_events: int = 500
    _lock: threading.Lock = field(default_factory=threading.Lock)
    _events: deque[CollectorEvent] = field(init=False)
    _next_seq: int = 1
    _commands: queue.Queue[Command] = field(default_factory=queue.Queue)
    _thumbnails: Thumbnails = field(default_factory=Thumbnails)
    _coverage: Coverage | None = None
    _status_json: bytes | None = None

    def __post_init__(self) -> None:
        self._events = deque(maxlen=self.max_events)

    # --- written by the loop ------------------------------------------------------------------

    def publish(self, **changes: Any) -> CollectorStatus:
        with self._lock:
            self.status = self.status.model_copy(update={**changes, "updated_unix": time.time()})
            self._status_json = None
            return self.status

    def event(self, kind: str, message: str, **data: Any) -> CollectorEvent:
        with self._lock:
            item = CollectorEvent(
                seq=self._next_seq, unix=time.time(), kind=kind, message=message, data=data
            )
            self._next_seq += 1
            self._events.append(item)
            return item

    def set_thumbnails(
        self, camera: npt.NDArray[np.uint8], tactile: npt.NDArray[np.uint8], sample_id: str
    ) -> None:
        with self._lock:  # frames are never mutated after capture, so no copy is needed
            self._thumbnails = Thumbnails(camera, tactile, sample_id)

    def set_coverage(self, coverage: Coverage | None) -> None:
        with self._lock:
            self._coverage = coverage

    def next_command(self, timeout: float | None = None) -> Command | None:
        try:
            if timeout is None or timeout <= 0:
                return self._commands.get_nowait()
            return self._commands.get(timeout=timeout)
        except queue.Empty:
            return None

    # --- read by the server -------------------------------------------------------------------

    def snapshot(self) -> CollectorStatus:
        with self._lock:
            return self.status

    def snapshot_json(self) -> bytes:
        """The status as JSON, serialized once per change however many clients poll it."""
        with self._lock:
            if self._status_json is None:
                self._status_json = self.status.model_dump_json().encode()
            return self._status_json

    def events_since(self, seq: int, limit: int = 200) -> list[CollectorEvent]:
        with self._lock:
            newer = [e for e in self._events if e.seq > seq]
        return newer[-limit:]

    def thumbnails(self) -> Thumbnails:
        with self._lock:
            return self._thumbnails

    def coverage(self) -> Coverage | None:
        with self._lock:
            return self._coverage

    def submit(self, command: Command) -> None:
        self._commands.put(command)
