"""What the DIGIT and the webcam share: an OpenCV V4L2 capture and a newest-frame grabber.

OpenCV's V4L2 backend keeps a ring of (by default) 4 driver buffers. When nobody dequeues them
they fill up, and the next ``read()`` hands back a frame that may be many frame periods old. A
collector that reads at a few hertz would therefore pair a tactile image with a pose the arm left
long ago. :class:`FrameGrabber` drains the ring continuously on its own thread and publishes a
frame to a reader only if the frame was provably produced after that reader asked for it.

"Provably produced after" uses, in this order:

1. the driver's buffer timestamp (``CAP_PROP_POS_MSEC``; uvcvideo stamps buffers with
   ``CLOCK_MONOTONIC``, the clock of :func:`time.monotonic_ns`), when it is plausible;
2. otherwise the grab's blocking: a ``grab()`` that had to wait found the ring empty, so the frame
   it returned was produced after the grab began. A grab that returned at once took a frame that
   was already queued, of unknown age, and never counts as fresh.

Frames are decoded (``retrieve()``, the expensive MJPEG step) only while a reader waits, so an
idle 1080p webcam costs almost no CPU.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import cv2
import numpy as np
import numpy.typing as npt

from hardware.errors import DeviceDisconnectedError, HardwareError, SensorTimeoutError

logger = logging.getLogger(__name__)

Image = npt.NDArray[np.uint8]


class VideoCaptureLike(Protocol):
    """The part of ``cv2.VideoCapture`` the drivers use (so tests can pass a fake)."""

    def isOpened(self) -> bool: ...  # noqa: N802 - OpenCV's spelling

    def grab(self) -> bool: ...

    def retrieve(self) -> tuple[bool, Image | None]: ...

    def set(self, prop_id: int, value: float) -> bool: ...

    def get(self, prop_id: int) -> float: ...

    def release(self) -> None: ...


CaptureFactory = Callable[[str, int], VideoCaptureLike]
"""``(path, api_preference) -> capture``; ``cv2.VideoCapture`` itself in production."""


class _CV2Capture:
    """``cv2.VideoCapture`` narrowed to uint8 frames (OpenCV's stubs allow any Mat)."""

    def __init__(self, path: str, api_preference: int) -> None:
        self._cap = cv2.VideoCapture(path, api_preference)

    def isOpened(self) -> bool:  # noqa: N802
        return bool(self._cap.isOpened())

    def grab(self) -> bool:
        return bool(self._cap.grab())

    def retrieve(self) -> tuple[bool, Image | None]:
        ok, image = self._cap.retrieve()
        if not ok or image is None:
            return False, None
        return True, np.asarray(image, dtype=np.uint8)

    def set(self, prop_id: int, value: float) -> bool:
        return bool(self._cap.set(prop_id, value))

    def get(self, prop_id: int) -> float:
        return float(self._cap.get(prop_id))

    def release(self) -> None:
        self._cap.release()


def cv2_capture(path: str, api_preference: int) -> VideoCaptureLike:
    """The production :data:`CaptureFactory`."""
    return _CV2Capture(path, api_preference)


def open_v4l2(factory: CaptureFactory, path: str, what: str) -> VideoCaptureLike:
    """Open ``path`` through the V4L2 backend or raise :class:`DeviceDisconnectedError`."""
    try:
        cap = factory(path, cv2.CAP_V4L2)
    except cv2.error as err:  # OpenCV raises for some invalid paths instead of returning closed
        raise DeviceDisconnectedError(f"{what}: cannot open {path}: {err}") from err
    if not cap.isOpened():
        cap.release()
        raise DeviceDisconnectedError(
            f"{what}: cannot open {path} (unplugged, or busy in another process?)"
        )
    return cap


def fourcc_code(text: str) -> int:
    if len(text) != 4:
        raise ValueError(f"a FOURCC has 4 characters, not {text!r}")
    return sum(ord(ch) << (8 * i) for i, ch in enumerate(text))


def fourcc_text(value: float) -> str:
    code = int(value)
    return "".join(chr((code >> (8 * i)) & 0xFF) for i in range(4))


@dataclass(frozen=True)
class PropertySetting:
    """One V4L2 control to set and check. ``tolerance`` None means the value is not read back."""

    prop: int
    name: str
    value: float
    tolerance: float | None = 0.0
    fourcc: bool = False


def apply_settings(
    cap: VideoCaptureLike, settings: Sequence[PropertySetting], what: str
) -> dict[str, float]:
    """Set each property in order and read it back; a refusal or mismatch names the property.

    V4L2 silently clamps or ignores many controls (a focus value off the device's step grid, an
    exposure while auto exposure is on), and OpenCV reports success anyway; only the read-back
    shows what the device really does. Returns the read-back values by name.
    """
    read_back: dict[str, float] = {}
    for s in settings:
        if not cap.set(s.prop, s.value):
            shown = fourcc_text(s.value) if s.fourcc else f"{s.value:g}"
            raise HardwareError(f"{what}: the device refused {s.name}={shown}")
        actual = cap.get(s.prop)
        read_back[s.name] = actual
        if s.tolerance is None:
            continue
        if s.fourcc:
            if int(actual) != int(s.value):
                raise HardwareError(
                    f"{what}: {s.name} reads back {fourcc_text(actual)!r} after setting "
                    f"{fourcc_text(s.value)!r}; the device does not offer that format"
                )
        elif not math.isfinite(actual) or abs(actual - s.value) > s.tolerance:
            raise HardwareError(
                f"{what}: {s.name} reads back {actual:g} after setting {s.value:g}; "
                "the device clamped or ignored it (check the value against `v4l2-ctl -L`)"
            )
    return read_back


@dataclass(frozen=True)
class RawFrame:
    """A decoded frame as the device delivered it (BGR), with when it was produced."""

    image: Image
    timestamp_ns: int  # Unix epoch nanoseconds
    produced_after_mono_ns: int  # a lower bound on the production time, monotonic clock
    sequence: int


class FrameGrabber:
    """Drains a capture on a thread and hands each reader a frame produced after it asked.

    ``open_capture`` opens *and configures* the device; it is called again to reopen after read
    failures (a USB replug can change the device node, so callers resolve the path inside it).
    """

    # A grab that took less than this found its frame already queued: not provably fresh.
    MIN_BLOCK_S = 0.0005
    # A driver timestamp older than this, or in the future, is not CLOCK_MONOTONIC: ignore it.
    PLAUSIBLE_AGE_S = 2.0

    def __init__(
        self,
        open_capture: Callable[[], VideoCaptureLike],
        what: str,
        *,
        failures_before_reopen: int = 3,
        reopen_attempts: int = 3,
        reopen_backoff_s: float = 0.2,
    ) -> None:
        self._open_capture = open_capture
        self._what = what
        self._failures_before_reopen = failures_before_reopen
        self._reopen_attempts = reopen_attempts
        self._reopen_backoff_s = reopen_backoff_s
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._cap: VideoCaptureLike | None = None
        self._latest: RawFrame | None = None
        self._waiting: list[int] = []  # monotonic start times of readers waiting for a frame
        self._error: HardwareError | None = None
        self._reopening = False
        self._sequence = 0

    # --- lifecycle ----------------------------------------------------------------------------

    def start(self) -> None:
        """Open the device (errors propagate to the caller) and start draining it."""
        if self._thread is not None and self._thread.is_alive():
            return
        cap = self._open_capture()
        with self._cond:
            self._cap = cap
            self._error = None
            self._latest = None
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"grab-{self._what}", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        thread = self._thread
        if thread is not None:
            # A grab blocks for at most about one frame period (or the V4L2 select timeout).
            thread.join(timeout=5.0)
            if thread.is_alive():
                logger.warning("%s: grabber thread did not stop; abandoning it", self._what)
        self._thread = None
        with self._cond:
            cap, self._cap = self._cap, None
            self._cond.notify_all()
        if cap is not None:
            cap.release()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # --- reading ------------------------------------------------------------------------------

    def read(self, timeout_s: float) -> RawFrame:
        """The first frame produced after this call began, within ``timeout_s``."""
        if not self.running and self._error is not None:
            # The grabber gave up earlier; the device may be back (replugged): try once more.
            try:
                self.start()
            except HardwareError as err:
                raise DeviceDisconnectedError(f"{self._what}: still unavailable: {err}") from err
        started = time.monotonic_ns()
        deadline = time.monotonic() + timeout_s
        with self._cond:
            self._waiting.append(started)
            try:
                while True:
                    frame = self._latest
                    if frame is not None and frame.produced_after_mono_ns >= started:
                        return frame
                    if self._error is not None:
                        raise self._error
                    if not self.running:
                        raise DeviceDisconnectedError(f"{self._what}: the grabber is not running")
                    remaining = deadline - time.monotonic()
                    if remaining <= 0:
                        state = " while reconnecting" if self._reopening else ""
                        raise SensorTimeoutError(
                            f"{self._what}: no fresh frame within {timeout_s:g} s{state}"
                        )
                    self._cond.wait(remaining)
            finally:
                self._waiting.remove(started)

    # --- the thread ---------------------------------------------------------------------------

    def _run(self) -> None:
        failures = 0
        while not self._stop.is_set():
            cap = self._cap
            if cap is None:
                return
            ok = self._grab_one(cap)
            if ok:
                failures = 0
                continue
            failures += 1
            if failures < self._failures_before_reopen:
                time.sleep(0.001)  # an unplugged device fails at once: do not spin
                continue
            failures = 0
            if not self._reopen(cap):
                return

    def _grab_one(self, cap: VideoCaptureLike) -> bool:
        grab_start = time.monotonic_ns()
        try:
            if not cap.grab():
                return False
        except cv2.error:
            return False
        grab_end = time.monotonic_ns()
        wall_end = time.time_ns()
        produced_after, from_driver = self._production_bound(cap, grab_start, grab_end)
        with self._cond:
            wanted = bool(self._waiting) and produced_after >= min(self._waiting)
        if not wanted:
            return True  # nobody needs it: skip the decode, the ring is drained anyway
        try:
            ok, image = cap.retrieve()
        except cv2.error:
            return False
        if not ok or image is None:
            return False
        # With a driver timestamp we know when the frame was produced; otherwise its arrival.
        timestamp = wall_end - (grab_end - produced_after) if from_driver else wall_end
        with self._cond:
            self._sequence += 1
            self._latest = RawFrame(image, timestamp, produced_after, self._sequence)
            self._cond.notify_all()
        return True

    def _production_bound(
        self, cap: VideoCaptureLike, grab_start: int, grab_end: int
    ) -> tuple[int, bool]:
        """A lower bound on when the grabbed frame was produced (monotonic ns; -1: unknown),
        and whether it is the driver's own timestamp."""
        try:
            msec = cap.get(cv2.CAP_PROP_POS_MSEC)
        except cv2.error:
            msec = 0.0
        if math.isfinite(msec) and msec > 0:
            stamp = int(msec * 1e6)
            if grab_end - int(self.PLAUSIBLE_AGE_S * 1e9) <= stamp <= grab_end:
                return stamp, True
        if grab_end - grab_start >= int(self.MIN_BLOCK_S * 1e9):
            return grab_start, False
        return -1, False

    def _reopen(self, old: VideoCaptureLike) -> bool:
        """Release and reopen after repeated read failures; False (error stored) if it fails."""
        logger.warning("%s: reads failing; reopening the device", self._what)
        with self._cond:
            self._reopening = True
            self._cap = None
        old.release()
        last: HardwareError | None = None
        try:
            for attempt in range(1, self._reopen_attempts + 1):
                if self._stop.wait(self._reopen_backoff_s * attempt):
                    return False
                try:
                    cap = self._open_capture()
                except HardwareError as err:
                    last = err
                    continue
                with self._cond:
                    self._cap = cap
                logger.info("%s: reopened after %d attempt(s)", self._what, attempt)
                return True
            with self._cond:
                self._cap = None
                self._error = DeviceDisconnectedError(
                    f"{self._what}: stopped delivering frames and could not be reopened "
                    f"({self._reopen_attempts} attempts): {last}"
                )
                self._cond.notify_all()
            return False
        finally:
            with self._cond:
                self._reopening = False
                self._cond.notify_all()
