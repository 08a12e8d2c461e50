"""A UVC webcam (Logitech BRIO in the paper) through OpenCV's V4L2 backend.

Configuration order matters with V4L2: the pixel format decides which sizes exist and the size
decides which frame rates exist, so FOURCC (MJPG: uncompressed 1080p is not offered at 30 fps
over USB) goes first, then width and height, then fps. Focus and exposure are set to manual before
their values, because a value set while the auto mode is on is ignored. Every setting is read back
(:func:`hardware.v4l2.apply_settings`): a camera that silently keeps autofocus would blur a whole
night of data.
"""

from __future__ import annotations

import logging
import os

import cv2
import numpy as np

from hardware.base import Camera, CameraFrame, GrayImage
from hardware.errors import HardwareError
from hardware.registry import RigContext
from hardware.v4l2 import (
    CaptureFactory,
    FrameGrabber,
    Image,
    PropertySetting,
    VideoCaptureLike,
    apply_settings,
    cv2_capture,
    fourcc_code,
    open_v4l2,
)
from schemas.hardware import WebcamConfig

logger = logging.getLogger(__name__)

# V4L2_CID_EXPOSURE_AUTO menu as OpenCV's V4L2 backend passes it through: 1 manual, 3 auto
# (aperture priority).
AUTO_EXPOSURE_MANUAL = 1.0


def webcam_settings(config: WebcamConfig) -> list[PropertySetting]:
    settings = [
        PropertySetting(cv2.CAP_PROP_FOURCC, "FOURCC", fourcc_code("MJPG"), fourcc=True),
        PropertySetting(cv2.CAP_PROP_FRAME_WIDTH, "frame width", config.width),
        PropertySetting(cv2.CAP_PROP_FRAME_HEIGHT, "frame height", config.height),
        # Frame intervals are rationals (1/30 may read back as 30.000030): allow a little.
        PropertySetting(cv2.CAP_PROP_FPS, "fps", config.fps, 0.5),
    ]
    if config.focus is not None:
        settings += [
            PropertySetting(cv2.CAP_PROP_AUTOFOCUS, "autofocus", 0),
            PropertySetting(cv2.CAP_PROP_FOCUS, "focus", config.focus),
        ]
    if config.exposure is not None:
        settings += [
            PropertySetting(cv2.CAP_PROP_AUTO_EXPOSURE, "auto exposure", AUTO_EXPOSURE_MANUAL),
            PropertySetting(cv2.CAP_PROP_EXPOSURE, "exposure", config.exposure),
        ]
    return settings


def centre_crop_gray(bgr: Image, crop_px: int, output_px: int) -> GrayImage:
    """Grayscale square of ``crop_px`` centred on the optical axis, resized to ``output_px``."""
    gray = bgr if bgr.ndim == 2 else np.asarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY), np.uint8)
    height, width = gray.shape[:2]
    if crop_px > min(height, width):
        raise HardwareError(f"webcam crop of {crop_px} px does not fit a {width}x{height} frame")
    top = (height - crop_px) // 2
    left = (width - crop_px) // 2
    crop = gray[top : top + crop_px, left : left + crop_px]
    if crop_px == output_px:
        return np.ascontiguousarray(crop)
    # INTER_AREA averages when shrinking (no aliasing of fabric weave); linear when enlarging.
    interp = cv2.INTER_AREA if output_px < crop_px else cv2.INTER_LINEAR
    return np.asarray(cv2.resize(crop, (output_px, output_px), interpolation=interp), np.uint8)


class Webcam(Camera):
    """:meth:`read` returns the first frame produced after the call, as a centre crop."""

    def __init__(
        self,
        config: WebcamConfig,
        *,
        capture_factory: CaptureFactory | None = None,
        reopen_attempts: int = 3,
        reopen_backoff_s: float = 0.2,
    ) -> None:
        super().__init__()
        if config.crop_px > min(config.width, config.height):
            raise HardwareError(
                f"webcam crop_px={config.crop_px} does not fit {config.width}x{config.height}"
            )
        self._config = config
        self._factory: CaptureFactory = capture_factory or cv2_capture
        self._what = f"webcam {config.device}"
        self._exposure: float | None = None
        self._grabber = FrameGrabber(
            self._open,
            self._what,
            reopen_attempts=reopen_attempts,
            reopen_backoff_s=reopen_backoff_s,
        )

    def _open(self) -> VideoCaptureLike:
        # Resolve a /dev/v4l/by-id link on every (re)open: a replug may renumber /dev/videoN.
        path = os.path.realpath(self._config.device)
        cap = open_v4l2(self._factory, path, self._what)
        try:
            read_back = apply_settings(cap, webcam_settings(self._config), self._what)
        except BaseException:
            cap.release()
            raise
        self._exposure = read_back.get("exposure")
        logger.info("%s: opened %s", self._what, path)
        return cap

    def _connect(self) -> None:
        self._grabber.start()

    def _disconnect(self) -> None:
        self._grabber.stop()

    def read(self) -> CameraFrame:
        self._require_connected()
        raw = self._grabber.read(self._config.timeout_s)
        return CameraFrame(
            image=centre_crop_gray(raw.image, self._config.crop_px, self._config.output_px),
            timestamp_ns=raw.timestamp_ns,
            mm_per_px=self._config.mm_per_px_at_output,
            serial=self._config.device,
            exposure=self._exposure,
        )


def make_webcam(config: WebcamConfig, context: RigContext) -> Webcam:
    """Registry factory (``hardware.webcam:make_webcam``)."""
    return Webcam(config)
