"""The DIGIT driver against a fake cv2.VideoCapture (see tests/hardware/fakes.py)."""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest

from hardware.digit import DigitSensor, find_digit, make_digit
from hardware.errors import DeviceDisconnectedError, HardwareError, SensorTimeoutError
from hardware.registry import RigContext
from schemas.hardware import DigitConfig
from schemas.rig import RigConfig
from tests.hardware.fakes import FakeCaptureDevice, FakeV4L2, Image, frame_index

SERIAL = "D20001"


class DigitRig:
    """A tmp /dev/v4l/by-id with one fake DIGIT behind it."""

    def __init__(self, root: Path, **device: object) -> None:
        self.by_id = root / "by-id"
        self.by_id.mkdir()
        self.node = root / "video4"
        self.node.touch()
        (self.by_id / f"usb-Facebook_DIGIT_{SERIAL}-video-index0").symlink_to(self.node)
        self.world = FakeV4L2()
        self.device = self.world.add(
            str(self.node),
            FakeCaptureDevice(fixed_size=True, **device),  # type: ignore[arg-type]
        )
        self.config = DigitConfig(serial=SERIAL, by_id_dir=str(self.by_id), timeout_s=0.5)

    def sensor(self, **config: object) -> DigitSensor:
        cfg = self.config.model_copy(update=config)
        return DigitSensor(cfg, capture_factory=self.world.open, reopen_backoff_s=0.02)


@pytest.fixture
def rig(tmp_path: Path) -> DigitRig:
    return DigitRig(tmp_path)


@pytest.fixture
def sensor(rig: DigitRig) -> Iterator[DigitSensor]:
    with rig.sensor() as s:
        yield s


# --- finding the device -----------------------------------------------------------------------


def test_find_by_serial(tmp_path: Path) -> None:
    by_id = tmp_path / "by-id"
    by_id.mkdir()
    nodes = {}
    for name, node in [
        ("usb-Facebook_DIGIT_D20001-video-index0", "video4"),
        ("usb-Facebook_DIGIT_D20001-video-index1", "video5"),  # metadata node
        ("usb-Facebook_DIGIT_D20017-video-index0", "video6"),
        ("usb-046d_Logitech_BRIO_ABC123-video-index0", "video0"),
    ]:
        nodes[node] = tmp_path / node
        nodes[node].touch()
        (by_id / name).symlink_to(nodes[node])
    assert find_digit("D20001", by_id) == os.path.realpath(nodes["video4"])
    assert find_digit("D20017", by_id) == os.path.realpath(nodes["video6"])
    with pytest.raises(DeviceDisconnectedError, match=r"D2000\b.*present: D20001, D20017"):
        find_digit("D2000", by_id)  # a prefix of a real serial is not a match
    with pytest.raises(DeviceDisconnectedError, match="present: none"):
        find_digit("D20001", tmp_path / "missing")


def test_connect_missing_sensor_raises(rig: DigitRig) -> None:
    with pytest.raises(DeviceDisconnectedError, match="D99999"):
        rig.sensor(serial="D99999").connect()


def test_settings_sent(rig: DigitRig) -> None:
    with rig.sensor(led_intensity=9, fps=30):
        pass
    sets = dict(rig.device.set_calls)
    assert sets[cv2.CAP_PROP_FRAME_WIDTH] == 320
    assert sets[cv2.CAP_PROP_FRAME_HEIGHT] == 240
    assert sets[cv2.CAP_PROP_FPS] == 30
    # LED intensity 9 for each of the R, G and B nibbles, as digit-interface encodes it
    assert sets[cv2.CAP_PROP_ZOOM] == 9 << 8 | 9 << 4 | 9 == 0x999
    assert set(rig.world.api_preferences) == {cv2.CAP_V4L2}


def test_refused_setting_names_it(rig: DigitRig) -> None:
    rig.device.refuse.add(cv2.CAP_PROP_ZOOM)
    with pytest.raises(HardwareError, match="LED intensity"):
        rig.sensor().connect()


# --- frames -----------------------------------------------------------------------------------


def test_frame_shape_and_metadata(sensor: DigitSensor, rig: DigitRig) -> None:
    frame = sensor.read()
    assert frame.image.shape == (320, 240, 3)
    assert frame.image.dtype == np.uint8
    assert frame.serial == SERIAL == sensor.serial
    assert frame.mm_per_px == rig.config.mm_per_px


@pytest.mark.parametrize("driver_timestamps", [False, True])
def test_stale_frames_never_returned(tmp_path: Path, driver_timestamps: bool) -> None:
    # The ring is full of frames from 0.3 s ago when the sensor is opened.
    rig = DigitRig(tmp_path, prefill_age_s=0.3, driver_timestamps=driver_timestamps)
    with rig.sensor() as sensor:
        for pause in (0.0, 0.0, 0.03, 0.0, 0.05, 0.0):
            time.sleep(pause)  # a reader slower than the sensor
            t0 = time.time_ns()
            frame = sensor.read()
            index = frame_index(int(frame.image[0, 0, 0]), rig.device)
            assert rig.device.production_wall_ns(index) >= t0
            assert frame.timestamp_ns >= t0


def test_fake_ring_really_holds_stale_frames(rig: DigitRig) -> None:
    """Control: without the grabber the fake returns a frame produced before the read began."""
    cap = rig.world.open(str(rig.node), cv2.CAP_V4L2)
    cap.grab()
    time.sleep(0.05)
    t0 = time.time_ns()
    ok, image = cap.read()
    assert ok and image is not None
    assert rig.device.production_wall_ns(frame_index(int(image[0, 0, 0]), rig.device)) < t0


def _pure(bgr: tuple[int, int, int]) -> object:
    def factory(index: int, height: int, width: int) -> Image:
        return np.full((height, width, 3), bgr, dtype=np.uint8)

    return factory


def test_colour_arrives_as_rgb(tmp_path: Path) -> None:
    rig = DigitRig(tmp_path, frame_factory=_pure((255, 0, 0)))  # pure blue in BGR
    with rig.sensor() as sensor:
        image = sensor.read().image
    assert (image == np.array([0, 0, 255], dtype=np.uint8)).all()  # pure blue in RGB


def test_orientation_matches_digit_interface(tmp_path: Path) -> None:
    def marked(index: int, height: int, width: int) -> Image:
        frame = np.zeros((height, width, 3), np.uint8)
        frame[0:4, width - 6 : width] = (0, 0, 255)  # red block, sensor top-right
        frame[0:4, 0:6] = (0, 255, 0)  # green block, sensor top-left
        return frame

    rig = DigitRig(tmp_path, frame_factory=marked)
    with rig.sensor() as sensor:
        image = sensor.read().image
    assert image.shape == (320, 240, 3)
    # digit-interface: transpose then flip rows = 90 degrees counter-clockwise.
    assert (image[0:6, 0:4] == (255, 0, 0)).all()  # sensor top-right -> top-left, RGB red
    assert (image[314:320, 0:4] == (0, 255, 0)).all()  # sensor top-left -> bottom-left
    assert image[:, 4:].max() == 0 and image[6:314].max() == 0
    sensor_frame = marked(0, 240, 320)
    expected = cv2.cvtColor(cv2.flip(cv2.transpose(sensor_frame), 0), cv2.COLOR_BGR2RGB)
    np.testing.assert_array_equal(image, expected)
    np.testing.assert_array_equal(image, np.rot90(sensor_frame[..., ::-1]))


def test_read_background_is_a_mean(sensor: DigitSensor) -> None:
    background = sensor.read_background(4)
    assert background.image.shape == (320, 240, 3)


# --- failures ---------------------------------------------------------------------------------


def test_timeout_when_frames_stop(rig: DigitRig) -> None:
    with rig.sensor(timeout_s=0.1) as sensor:
        sensor.read()
        rig.device.stalled = True
        with pytest.raises(SensorTimeoutError, match="no fresh frame"):
            sensor.read()
        rig.device.stalled = False
        t0 = time.time_ns()
        frame = sensor.read()  # frames buffered during the stall are not returned
        assert (
            rig.device.production_wall_ns(frame_index(int(frame.image[0, 0, 0]), rig.device)) >= t0
        )


def test_unplug_and_replug_reopens(rig: DigitRig) -> None:
    with rig.sensor() as sensor:
        sensor.read()
        rig.device.plugged = False
        threading.Timer(0.05, lambda: setattr(rig.device, "plugged", True)).start()
        frame = sensor.read()
        assert frame.image.shape == (320, 240, 3)
        assert rig.device.opens >= 2


def test_unplug_for_good_is_disconnected_error(rig: DigitRig) -> None:
    with rig.sensor(timeout_s=2.0) as sensor:
        sensor.read()
        rig.device.plugged = False
        with pytest.raises(DeviceDisconnectedError, match="could not be reopened"):
            sensor.read()
        with pytest.raises(DeviceDisconnectedError):
            sensor.read()  # still gone
        rig.device.plugged = True
        assert sensor.read().image.shape == (320, 240, 3)  # back after a replug


def test_wrong_frame_size_is_reported(tmp_path: Path) -> None:
    rig = DigitRig(tmp_path, width=640, height=480)
    rig.device.readback = {cv2.CAP_PROP_FRAME_WIDTH: 320.0, cv2.CAP_PROP_FRAME_HEIGHT: 240.0}
    with rig.sensor() as sensor, pytest.raises(HardwareError, match="shape"):
        sensor.read()


def test_factory(rig: DigitRig) -> None:
    sensor = make_digit(rig.config, RigContext(RigConfig(tactile=rig.config)))
    assert isinstance(sensor, DigitSensor)
    assert sensor.serial == SERIAL


@pytest.mark.hardware
@pytest.mark.skipif(not os.environ.get("SSVTP_DIGIT_SERIAL"), reason="SSVTP_DIGIT_SERIAL not set")
def test_real_digit_reads() -> None:
    config = DigitConfig(serial=os.environ["SSVTP_DIGIT_SERIAL"])
    with DigitSensor(config) as sensor:
        frame = sensor.read()
    assert frame.image.shape == (320, 240, 3)
