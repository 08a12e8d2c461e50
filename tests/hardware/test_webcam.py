"""The webcam driver against a fake cv2.VideoCapture (see tests/hardware/fakes.py)."""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable

import cv2
import numpy as np
import pytest

from hardware.errors import DeviceDisconnectedError, HardwareError, SensorTimeoutError
from hardware.registry import RigContext
from hardware.v4l2 import fourcc_code
from hardware.webcam import Webcam, make_webcam
from schemas.hardware import WebcamConfig
from schemas.rig import RigConfig
from tests.hardware.fakes import FakeCaptureDevice, FakeV4L2, Image, frame_index

PATH = "/dev/fake-video0"


def make(
    frame_factory: Callable[[int, int, int], Image] | None = None, **config: object
) -> tuple[Webcam, FakeCaptureDevice, FakeV4L2]:
    world = FakeV4L2()
    device = FakeCaptureDevice(width=640, height=480)
    if frame_factory is not None:
        device.frame_factory = frame_factory
    world.add(PATH, device)
    values: dict[str, object] = dict(
        device=PATH,
        width=640,
        height=480,
        fps=30.0,
        focus=30,
        exposure=150,
        crop_px=320,
        output_px=256,
        timeout_s=0.5,
    )
    values.update(config)
    cfg = WebcamConfig.model_validate(values)
    return Webcam(cfg, capture_factory=world.open, reopen_backoff_s=0.02), device, world


def test_settings_order_and_values() -> None:
    cam, device, world = make()
    with cam:
        pass
    props = [p for p, _ in device.set_calls]
    assert props == [
        cv2.CAP_PROP_FOURCC,  # format first: it decides which sizes exist
        cv2.CAP_PROP_FRAME_WIDTH,
        cv2.CAP_PROP_FRAME_HEIGHT,
        cv2.CAP_PROP_FPS,
        cv2.CAP_PROP_AUTOFOCUS,  # manual before the value, or the value is ignored
        cv2.CAP_PROP_FOCUS,
        cv2.CAP_PROP_AUTO_EXPOSURE,
        cv2.CAP_PROP_EXPOSURE,
    ]
    values = dict(device.set_calls)
    assert values[cv2.CAP_PROP_FOURCC] == fourcc_code("MJPG")
    assert values[cv2.CAP_PROP_AUTOFOCUS] == 0
    assert values[cv2.CAP_PROP_FOCUS] == 30
    assert values[cv2.CAP_PROP_AUTO_EXPOSURE] == 1
    assert values[cv2.CAP_PROP_EXPOSURE] == 150
    assert world.api_preferences == [cv2.CAP_V4L2]


def test_auto_focus_and_exposure_left_alone() -> None:
    cam, device, _ = make(focus=None, exposure=None)
    with cam:
        assert cam.read().exposure is None
    props = {p for p, _ in device.set_calls}
    assert not props & {cv2.CAP_PROP_AUTOFOCUS, cv2.CAP_PROP_FOCUS, cv2.CAP_PROP_EXPOSURE}


@pytest.mark.parametrize(
    ("prop", "readback", "refuse", "message"),
    [
        (cv2.CAP_PROP_FOCUS, 35.0, False, "focus reads back 35 after setting 30"),
        (cv2.CAP_PROP_AUTOFOCUS, None, True, "refused autofocus=0"),
        (cv2.CAP_PROP_EXPOSURE, 156.0, False, "exposure reads back 156"),
        (cv2.CAP_PROP_AUTO_EXPOSURE, 3.0, False, "auto exposure reads back 3"),
        (cv2.CAP_PROP_FOURCC, float(fourcc_code("YUYV")), False, "FOURCC reads back 'YUYV'"),
        (cv2.CAP_PROP_FRAME_WIDTH, 1280.0, False, "frame width reads back 1280"),
        (cv2.CAP_PROP_FPS, 15.0, False, "fps reads back 15"),
    ],
)
def test_property_read_back_failure_is_clear(
    prop: int, readback: float | None, refuse: bool, message: str
) -> None:
    cam, device, _ = make()
    if refuse:
        device.refuse.add(prop)
    else:
        assert readback is not None
        device.readback[prop] = readback
    with pytest.raises(HardwareError, match=message):
        cam.connect()
    assert not cam.is_connected


def test_frame_is_gray_square_crop() -> None:
    cam, _, _ = make()
    with cam:
        frame = cam.read()
    assert frame.image.shape == (256, 256)
    assert frame.image.dtype == np.uint8
    assert frame.mm_per_px == 0.125
    assert frame.exposure == 150


@pytest.mark.parametrize(
    ("bgr", "gray"), [((255, 0, 0), 29), ((0, 0, 255), 76), ((0, 255, 0), 150)]
)
def test_colour_order_is_bgr_at_the_boundary(bgr: tuple[int, int, int], gray: int) -> None:
    """OpenCV delivers BGR: a pure blue frame must come out as blue's luma (29), not red's."""

    def pure(index: int, height: int, width: int) -> Image:
        return np.full((height, width, 3), bgr, dtype=np.uint8)

    cam, _, _ = make(pure)
    with cam:
        image = cam.read().image
    assert int(image.min()) == int(image.max()) == gray


def test_crop_is_centred_and_not_flipped() -> None:
    def marked(index: int, height: int, width: int) -> Image:
        frame = np.zeros((height, width, 3), np.uint8)
        top, left = (height - 320) // 2, (width - 320) // 2
        frame[top : top + 20, left : left + 20] = 255  # top-left corner of the crop
        frame[:top] = 128  # outside the crop: must not show
        return frame

    cam, _, _ = make(marked, output_px=320)
    with cam:
        image = cam.read().image
    assert image.shape == (320, 320)
    assert (image[:20, :20] == 255).all()
    assert image[20:].max() == 0 and image[:, 20:].max() == 0


def test_stale_frames_never_returned() -> None:
    cam, device, _ = make()
    device.prefill_age_s = 0.3
    with cam:
        for pause in (0.0, 0.03, 0.0, 0.05):
            time.sleep(pause)
            t0 = time.time_ns()
            frame = cam.read()
            index = frame_index(int(frame.image[0, 0]), device)
            assert device.production_wall_ns(index) >= t0
            assert frame.timestamp_ns >= t0
        device.stalled = True  # a hiccup: the ring fills with frames older than the next read
        time.sleep(0.05)
        threading.Timer(0.02, lambda: setattr(device, "stalled", False)).start()
        t0 = time.time_ns()
        frame = cam.read()
        assert device.production_wall_ns(frame_index(int(frame.image[0, 0]), device)) >= t0


def test_timeout() -> None:
    cam, device, _ = make(timeout_s=0.1)
    with cam:
        device.stalled = True
        with pytest.raises(SensorTimeoutError):
            cam.read()
        device.stalled = False


def test_unplug_reopen_and_gone() -> None:
    cam, device, _ = make(timeout_s=2.0)
    with cam:
        cam.read()
        device.plugged = False
        threading.Timer(0.05, lambda: setattr(device, "plugged", True)).start()
        assert cam.read().image.shape == (256, 256)
        device.plugged = False
        with pytest.raises(DeviceDisconnectedError):
            cam.read()


def test_crop_larger_than_frame_refused() -> None:
    with pytest.raises(HardwareError, match="does not fit"):
        make(crop_px=600)


def test_factory() -> None:
    config = WebcamConfig(device=PATH)
    assert isinstance(make_webcam(config, RigContext(RigConfig(camera=config))), Webcam)


@pytest.mark.hardware
@pytest.mark.skipif(not os.environ.get("SSVTP_WEBCAM_DEVICE"), reason="SSVTP_WEBCAM_DEVICE not set")
def test_real_webcam_reads() -> None:
    with Webcam(WebcamConfig(device=os.environ["SSVTP_WEBCAM_DEVICE"])) as cam:
        assert cam.read().image.shape == (256, 256)
