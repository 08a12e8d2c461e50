"""The operator page in a real headless Chromium, against a real server and the driver thread."""

from __future__ import annotations

import re
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

from api.server import RunningServer
from collector.board import StatusBoard
from schemas.collector import CollectorState, UploadStatus
from tests.api.conftest import TOKEN, Driver
from tests.browser import CHROMIUM, CHROMIUM_ARGS, EXPECT_TIMEOUT_MS, needs_chromium

if TYPE_CHECKING:
    from playwright.sync_api import Browser

SCREENSHOT = Path("/tmp/operator_page.png")
PHONE_SCREENSHOT = Path("/tmp/operator_page_phone.png")

pytestmark = [
    pytest.mark.browser,
    needs_chromium,
]

sync_api = pytest.importorskip("playwright.sync_api", reason="needs the playwright package")
expect = sync_api.expect
expect.set_options(timeout=EXPECT_TIMEOUT_MS)


@pytest.fixture(scope="module")
def browser() -> Iterator[Browser]:
    with sync_api.sync_playwright() as playwright:
        chromium = playwright.chromium.launch(
            executable_path=str(CHROMIUM), args=CHROMIUM_ARGS, headless=True
        )
        yield chromium
        chromium.close()


def test_operator_page_end_to_end(
    browser: Browser, server: RunningServer, driver: Driver, board: StatusBoard
) -> None:
    driver.start_round("first surface: felt and a hidden nut")
    page = browser.new_page(viewport={"width": 1280, "height": 1000})
    page.goto(server.url + "/")
    expect(page.locator("#state")).to_have_text("collecting")
    expect(page.locator("#connection")).to_have_text("live")
    progress = page.locator("#progress")
    expect(progress).to_have_attribute("aria-valuemax", "20")
    expect(progress).to_have_attribute("aria-valuenow", "0")
    expect(page.locator("#camera-none")).to_be_visible()  # nothing captured yet

    # the bar follows the samples as the driver publishes them
    for n in range(1, 6):
        driver.publish_sample()
        time.sleep(0.05)
        if n == 2:
            expect(progress).to_have_attribute("aria-valuenow", re.compile(r"[1-5]"))
    expect(progress).to_have_attribute("aria-valuenow", "5")
    expect(page.locator("#progress-text")).to_have_text("5 / 20")
    expect(page.locator("#rate")).to_have_text("12.5 pairs/min")
    expect(page.locator("#eta")).to_have_text("1 min 12 s")
    expect(page.locator("#camera-img")).to_be_visible()
    expect(page.locator("#tactile-img")).to_be_visible()
    expect(page.locator("#coverage-img")).to_be_visible()
    expect(page.locator("#sample-id")).to_have_text("r001-s00005")
    expect(page.locator("#events li").first).to_contain_text("r001-s00005")  # newest first
    assert page.locator("#tactile-img").evaluate("img => img.naturalWidth") == 60

    # the driver finishes the round and asks for a reset
    prompt = driver.raise_reset()
    expect(page.locator("#prompt")).to_be_visible()
    expect(page.locator("#state")).to_have_text("awaiting reset")
    expect(page.locator("#prompt-title")).to_have_text("Reset the surface")
    expect(page.locator("#prompt-steps li")).to_have_count(3)
    expect(page.locator("#fault-banner")).to_be_hidden()
    page.fill("#description", "grey wool sweater, denim with a seam, black thread on felt")
    page.fill("#objects", "7")
    page.locator("#progress").scroll_into_view_if_needed()
    page.screenshot(path=str(SCREENSHOT), full_page=True)

    # without the token: refused, and the collector hears nothing
    page.click("#prompt-confirm")
    expect(page.locator("#prompt-result")).to_contain_text("Refused")
    expect(page.locator("#prompt-result")).to_contain_text("DATA_DIR/operator_token")
    assert driver.commands == []
    expect(page.locator("#prompt")).to_be_visible()

    # with a wrong one: refused as well
    page.fill("#prompt-token", "not-the-token")
    page.click("#prompt-confirm")
    expect(page.locator("#prompt-result")).to_contain_text("Refused")
    assert driver.commands == []

    # with the token: the driver gets the confirm and the page goes back to collecting
    page.fill("#prompt-token", TOKEN)
    page.click("#prompt-confirm")
    command = driver.wait_for("confirm")
    assert command.prompt_id == prompt.id
    assert command.confirmation is not None
    assert command.confirmation.description == (
        "grey wool sweater, denim with a seam, black thread on felt"
    )
    assert command.confirmation.objects == 7
    expect(page.locator("#state")).to_have_text("collecting")
    expect(page.locator("#prompt")).to_be_hidden()
    expect(page.locator("#round")).to_contain_text("grey wool sweater")
    # the token is remembered, in both fields, across a reload
    page.reload()
    expect(page.locator("#token")).to_have_value(TOKEN)
    expect(page.locator("#prompt-token")).to_have_value(TOKEN)

    # a fault: red banner with what to do, and "I have fixed it" confirms it
    fault = driver.raise_fault()
    banner = page.locator("#fault-banner")
    expect(banner).to_be_visible()
    expect(page.locator("#state")).to_have_text("faulted")
    expect(page.locator("#fault-title")).to_have_text("Tactile sensor not responding")
    expect(page.locator("#fault-steps li").first).to_have_text("Check the USB cable of the DIGIT")
    expect(page.locator("#fault-code")).to_contain_text("tactile_timeout")
    assert banner.evaluate("el => getComputedStyle(el).borderTopColor") == "rgb(220, 38, 38)"
    page.screenshot(path=str(SCREENSHOT.with_name("operator_page_fault.png")), full_page=True)
    page.click("#fault-confirm")
    fixed = driver.wait_for("confirm", timeout=5.0)
    assert fixed is not None
    expect(banner).to_be_hidden()
    assert [c.prompt_id for c in driver.commands if c.name == "confirm"] == [prompt.id, fault.id]

    # pause and resume from the controls
    page.click("#pause")
    expect(page.locator("#state")).to_have_text("paused")
    expect(page.locator("#resume")).to_be_enabled()
    page.click("#resume")
    expect(page.locator("#state")).to_have_text("collecting")
    page.close()


def test_phone_viewport(
    browser: Browser, server: RunningServer, driver: Driver, board: StatusBoard
) -> None:
    driver.start_round()
    for _ in range(3):
        driver.publish_sample()
    driver.raise_reset()
    context = browser.new_context(
        viewport={"width": 390, "height": 844}, device_scale_factor=2, is_mobile=True
    )
    page = context.new_page()
    page.goto(server.url + "/")
    expect(page.locator("#prompt")).to_be_visible()
    expect(page.locator("#camera-img")).to_be_visible()
    # nothing wider than the phone: no sideways scrolling
    assert page.evaluate("document.documentElement.scrollWidth") <= 390
    # touch targets at least 44 px high
    for selector in ["#prompt-confirm", "#pause", "#resume", "#stop"]:
        box = page.locator(selector).bounding_box()
        assert box is not None and box["height"] >= 44, selector
    page.screenshot(path=str(PHONE_SCREENSHOT), full_page=True)
    context.close()


def test_polling_fallback_without_event_source(
    browser: Browser, server: RunningServer, driver: Driver, board: StatusBoard
) -> None:
    page = browser.new_page()
    page.add_init_script("delete window.EventSource")  # as in a browser without SSE
    page.goto(server.url + "/")
    expect(page.locator("#connection")).to_have_text("polling every 2 s")
    board.publish(state=CollectorState.PAUSED)
    expect(page.locator("#state")).to_have_text("paused", timeout=6000)
    page.close()


def test_the_upload_backlog_shows_when_shards_go_to_a_store(
    browser: Browser, server: RunningServer, driver: Driver, board: StatusBoard
) -> None:
    page = browser.new_page()
    page.goto(server.url + "/")
    expect(page.locator("#connection")).to_have_text("live")
    expect(page.locator("#upload")).to_be_hidden()  # no store configured: nothing to show
    error = "upload of r0003_p001.mcap failed (EndpointConnectionError); retrying in 8 s"
    board.publish(
        upload=UploadStatus(
            target="s3://lab/ssvtp/rig-a/",
            state="retrying",
            pending=3,
            pending_bytes=45_000_000,
            uploaded=7,
            last_error=error,
            retry_unix=time.time() + 8,
        )
    )
    expect(page.locator("#upload")).to_be_visible()
    expect(page.locator("#upload-pending")).to_have_text("3")
    expect(page.locator("#upload-bytes")).to_have_text("(45.0 MB)")
    expect(page.locator("#upload-state")).to_contain_text("retrying, next try")
    expect(page.locator("#upload-error")).to_have_text(error)
    expect(page.locator("#upload-target")).to_have_text("s3://lab/ssvtp/rig-a/")
    page.screenshot(path=str(SCREENSHOT.with_name("operator_page_upload.png")), full_page=True)
    board.publish(
        upload=UploadStatus(
            target="s3://lab/ssvtp/rig-a/", state="idle", pending=0, pending_bytes=0, uploaded=10
        )
    )
    expect(page.locator("#upload-pending")).to_have_text("0")
    expect(page.locator("#upload-done")).to_have_text("10")
    expect(page.locator("#upload-error")).to_be_hidden()
    page.close()
