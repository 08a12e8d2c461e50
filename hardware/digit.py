"""DIGIT tactile sensor through OpenCV's V4L2 backend (no vendor library).

The vendor's ``digit-interface`` is CC BY-NC and depends on ``opencv-python`` (which clashes with
the headless build we use), so this talks V4L2 directly and reproduces what it does:

- the device is found by its serial, which udev puts in the ``/dev/v4l/by-id`` link name
  (``usb-Facebook_DIGIT_D20001-video-index0``; ``index0`` is the capture node);
- QVGA: the sensor streams 320 wide x 240 high;
- the LED intensity is the UVC zoom control (``CAP_PROP_ZOOM``), encoded as digit-interface
  0.2.1's ``set_intensity`` does: one nibble per LED colour (R, G, B), ``i<<8 | i<<4 | i``, so
  15 is 4095 (its default); a bare 0-15 would light the blue LED alone on firmware >= 200;
- orientation: ``digit_interface.Digit.get_frame()`` does ``cv2.transpose`` then
  ``cv2.flip(frame, 0)``, i.e. a 90 degree counter-clockwise rotation, giving 320 rows x 240
  columns. We do exactly that, so our frames line up with the public SSVTP/TVL tactile images and
  every other DIGIT user's: sensor pixel (row r, column c) lands at (319 - c, r); the sensor's
  top-right corner becomes the top-left one;
- colour: OpenCV decodes to BGR; every image inside the project is RGB, converted here.
"""

from __future__ import annotations

import logging
import os
import re
from pathlib import Path

import cv2
import numpy as np

from hardware.base import TactileFrame, TactileSensor
from hardware.errors import DeviceDisconnectedError, HardwareError
from hardware.registry import RigContext
from hardware.v4l2 import (
    CaptureFactory,
    FrameGrabber,
    Image,
    PropertySetting,
    VideoCaptureLike,
    apply_settings,
    cv2_capture,
    open_v4l2,
)
from schemas.hardware import DigitConfig

logger = logging.getLogger(__name__)

SENSOR_WIDTH = 320  # QVGA as streamed, before the transpose
SENSOR_HEIGHT = 240
_BY_ID_NAME = re.compile(r"(?:^|[_-])(?P<serial>[A-Za-z0-9]+)-video-index(?P<index>\d+)$")


def find_digit(serial: str, by_id_dir: str | os.PathLike[str]) -> str:
    """The capture device of the DIGIT with ``serial``, resolved to its ``/dev/videoN`` node.

    Raises :class:`DeviceDisconnectedError` naming the DIGITs that *are* present, which turns
    a typo in the configuration into an obvious message.
    """
    directory = Path(by_id_dir)
    candidates: list[tuple[int, Path]] = []
    others: set[str] = set()
    try:
        entries = sorted(directory.iterdir())
    except OSError:
        entries = []
    for entry in entries:
        match = _BY_ID_NAME.search(entry.name)
        if match is None or "DIGIT" not in entry.name.upper():
            continue
        if match["serial"] == serial:
            candidates.append((int(match["index"]), entry))
        else:
            others.add(match["serial"])
    if not candidates:
        present = ", ".join(sorted(others)) or "none"
        raise DeviceDisconnectedError(
            f"no DIGIT with serial {serial} in {directory} (DIGITs present: {present}); "
            "is it plugged in?"
        )
    # index0 is the video capture node; higher indices are metadata nodes.
    _, link = min(candidates)
    return os.path.realpath(link)


def led_control_value(intensity: int) -> int:
    """The ``CAP_PROP_ZOOM`` value for all three LEDs at ``intensity`` (0-15)."""
    return intensity << 8 | intensity << 4 | intensity


def orient_and_convert(bgr: Image) -> Image:
    """Sensor frame (240, 320, 3) BGR -> the project's (320, 240, 3) RGB, as digit-interface."""
    if bgr.shape != (SENSOR_HEIGHT, SENSOR_WIDTH, 3):
        raise HardwareError(
            f"DIGIT delivered a frame of shape {bgr.shape}, expected "
            f"({SENSOR_HEIGHT}, {SENSOR_WIDTH}, 3) (QVGA)"
        )
    rotated = cv2.flip(cv2.transpose(bgr), 0)
    return np.ascontiguousarray(cv2.cvtColor(rotated, cv2.COLOR_BGR2RGB), dtype=np.uint8)


class DigitSensor(TactileSensor):
    """A DIGIT found by serial; :meth:`read` returns the first frame produced after the call."""

    def __init__(
        self,
        config: DigitConfig,
        *,
        capture_factory: CaptureFactory | None = None,
        reopen_attempts: int = 3,
        reopen_backoff_s: float = 0.2,
    ) -> None:
        super().__init__()
        self._config = config
        self._factory: CaptureFactory = capture_factory or cv2_capture
        self._what = f"DIGIT {config.serial}"
        self._grabber = FrameGrabber(
            self._open,
            self._what,
            reopen_attempts=reopen_attempts,
            reopen_backoff_s=reopen_backoff_s,
        )

    @property
    def serial(self) -> str:
        return self._config.serial

    def _open(self) -> VideoCaptureLike:
        # Resolved on every (re)open: after a replug the same DIGIT may get another /dev/videoN.
        path = find_digit(self._config.serial, self._config.by_id_dir)
        cap = open_v4l2(self._factory, path, self._what)
        try:
            apply_settings(
                cap,
                [
                    PropertySetting(cv2.CAP_PROP_FRAME_WIDTH, "frame width", SENSOR_WIDTH),
                    PropertySetting(cv2.CAP_PROP_FRAME_HEIGHT, "frame height", SENSOR_HEIGHT),
                    # The DIGIT reports its frame interval; anything within 1 fps is the mode.
                    PropertySetting(cv2.CAP_PROP_FPS, "fps", float(self._config.fps), 1.0),
                    PropertySetting(
                        cv2.CAP_PROP_ZOOM,
                        "LED intensity (zoom)",
                        led_control_value(self._config.led_intensity),
                    ),
                ],
                self._what,
            )
        except BaseException:
            cap.release()
            raise
        logger.info("%s: opened %s", self._what, path)
        return cap

    def _connect(self) -> None:
        self._grabber.start()

    def _disconnect(self) -> None:
        self._grabber.stop()

    def read(self) -> TactileFrame:
        self._require_connected()
        raw = self._grabber.read(self._config.timeout_s)
        return TactileFrame(
            image=orient_and_convert(raw.image),
            timestamp_ns=raw.timestamp_ns,
            mm_per_px=self._config.mm_per_px,
            serial=self._config.serial,
        )


def make_digit(config: DigitConfig, context: RigContext) -> DigitSensor:
    """Registry factory (``hardware.digit:make_digit``)."""
    return DigitSensor(config)
