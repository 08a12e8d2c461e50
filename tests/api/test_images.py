"""Thumbnails and the coverage map come back as PNGs that decode to what was published."""

from __future__ import annotations

import cv2
import httpx
import numpy as np
import numpy.typing as npt

from collector.board import StatusBoard
from tests.api.conftest import Driver

BASE = "/api/v1/collector"


def decode(response: httpx.Response) -> npt.NDArray[np.uint8]:
    assert response.status_code == 200
    assert response.headers["content-type"] == "image/png"
    assert response.content.startswith(b"\x89PNG\r\n\x1a\n")
    image = cv2.imdecode(np.frombuffer(response.content, np.uint8), cv2.IMREAD_UNCHANGED)
    assert image is not None
    return np.asarray(image, dtype=np.uint8)


def test_404_before_any_image(client: httpx.Client) -> None:
    for path in ["/thumbnails/camera.png", "/thumbnails/tactile.png", "/coverage.png"]:
        response = client.get(BASE + path)
        assert response.status_code == 404
        assert response.json()["detail"]


def test_thumbnails_decode_and_keep_colour(client: httpx.Client, driver: Driver) -> None:
    driver.start_round()
    sample_id = driver.publish_sample()
    camera = decode(client.get(BASE + "/thumbnails/camera.png"))
    assert camera.shape == (64, 64) and int(camera[0, 0]) == 37
    response = client.get(BASE + "/thumbnails/tactile.png")
    tactile = decode(response)
    assert tactile.shape == (80, 60, 3)
    assert tactile[0, 0].tolist() == [0, 0, 255]  # red published as RGB is red as BGR
    assert response.headers["cache-control"] == "no-cache"
    etag = response.headers["etag"]
    assert sample_id in etag

    same = client.get(BASE + "/thumbnails/tactile.png", headers={"If-None-Match": etag})
    assert same.status_code == 304 and same.content == b""
    driver.publish_sample()
    newer = client.get(BASE + "/thumbnails/tactile.png", headers={"If-None-Match": etag})
    assert newer.status_code == 200 and newer.headers["etag"] != etag


def test_coverage_shows_done_skipped_and_pending(client: httpx.Client, driver: Driver) -> None:
    driver.start_round()
    empty = decode(client.get(BASE + "/coverage.png"))
    assert empty.ndim == 3 and empty.shape[0] > 100

    def count(image: npt.NDArray[np.uint8], bgr: tuple[int, int, int]) -> int:
        return int(np.all(image == np.array(bgr, np.uint8), axis=-1).sum())

    green, orange, grey = (80, 175, 40), (0, 140, 255), (190, 190, 190)
    assert count(empty, green) == 0 and count(empty, grey) > 0
    for _ in range(3):
        driver.publish_sample()
    driver.skip_point()
    response = client.get(BASE + "/coverage.png")
    image = decode(response)
    assert count(image, green) > 0 and count(image, orange) > 0 and count(image, grey) > 0
    # 3 of 20 dots done, 1 skipped: the areas say so
    assert 2.0 < count(image, green) / count(image, orange) < 4.0
    etag = response.headers["etag"]
    assert client.get(BASE + "/coverage.png", headers={"If-None-Match": etag}).status_code == 304


def test_coverage_404_when_round_ends(client: httpx.Client, board: StatusBoard) -> None:
    board.set_coverage(None)
    assert client.get(BASE + "/coverage.png").status_code == 404
