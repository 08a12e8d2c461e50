"""``ssvtp collect`` as a user runs it: a real process, a real socket, a real browser."""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, HTTPServer
from pathlib import Path
from typing import Any, ClassVar

import httpx
import pytest

from collector.progress import load_index
from schemas.shards import INPROGRESS_SUFFIX, QUARANTINE_DIR, SHARD_DIR
from tests.browser import CHROMIUM, CHROMIUM_ARGS, EXPECT_TIMEOUT_MS, needs_chromium
from tests.collector.conftest import small_config_text

URL_LINE = re.compile(r"operator page (http://\S+)")
TOKEN_LINE = re.compile(r"operator token (\S+) \(saved")
# The collector prints its URL 8 s after start beside a training run (torch's import); at
# nice 19 under 2-3 such jobs on 2 cores it took over 30 s. A failed start still fails.
START_TIMEOUT_S = 90.0


class Collect:
    """A running ``ssvtp collect`` with its output, URL and token."""

    def __init__(self, *args: str) -> None:
        self.lines: list[str] = []
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "ssvtp.cli", "collect", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        threading.Thread(target=self._read, daemon=True).start()
        try:
            self.url = self._wait_for(URL_LINE, START_TIMEOUT_S)
        except BaseException:  # never leave a collector running behind a failed start
            self.proc.kill()
            self.proc.wait(10)
            raise
        self.token: str | None = None

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def _wait_for(self, pattern: re.Pattern[str], timeout: float = 30.0) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for line in list(self.lines):
                if m := pattern.search(line):
                    return m.group(1)
            if self.proc.poll() is not None and not any(pattern.search(x) for x in self.lines):
                break
            time.sleep(0.02)
        raise AssertionError(f"no {pattern.pattern!r} in output:\n" + "\n".join(self.lines))

    def read_token(self) -> str:
        self.token = self._wait_for(TOKEN_LINE)
        return self.token

    def status(self) -> dict[str, Any]:
        response = httpx.get(self.url + "api/v1/collector/status", timeout=5)
        response.raise_for_status()
        result: dict[str, Any] = response.json()
        return result

    def wait_status(self, key: str, value: object, timeout: float = 60.0) -> dict[str, Any]:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            status = self.status()
            if status[key] == value:
                return status
            time.sleep(0.05)
        raise AssertionError(f"{key} never became {value!r}: {self.status()}")

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        return self.proc.wait(timeout=60)


@pytest.fixture
def collects() -> Iterator[list[Collect]]:
    running: list[Collect] = []
    yield running
    for c in running:
        if c.proc.poll() is None:
            c.proc.kill()
            c.proc.wait(10)


def test_prints_url_and_token_once_and_stops_cleanly_on_sigterm(
    tmp_path: Path, collects: list[Collect]
) -> None:
    data = tmp_path / "data"
    first = Collect("--data", str(data), "--port", "0", "--target", "100000", "--auto-reset")
    collects.append(first)
    token = first.read_token()
    assert (data / "operator_token").read_text().strip() == token
    assert (data / "operator_token").stat().st_mode & 0o777 == 0o600
    first.wait_status("state", "collecting")
    deadline = time.monotonic() + 60  # a loaded machine may take seconds to store the first pair
    while first.status()["acknowledged"] == 0 and time.monotonic() < deadline:
        time.sleep(0.1)
    assert first.stop() == 0
    shard_dir = data / SHARD_DIR
    assert not list(shard_dir.glob(f"*{INPROGRESS_SUFFIX}"))  # the shard was finished
    stored = load_index(shard_dir).acknowledged
    assert stored > 0
    assert any("SIGTERM" in line for line in first.lines)

    second = Collect(
        "--data", str(data), "--port", "0", "--target", str(stored + 3), "--auto-reset"
    )
    collects.append(second)
    assert second.proc.wait(timeout=60) == 0
    assert not any(TOKEN_LINE.search(line) for line in second.lines)  # printed only once
    assert any("operator token in" in line for line in second.lines)
    assert load_index(shard_dir).acknowledged == stored + 3


def test_bad_flags_and_config_give_one_line_errors(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[rig.stamp]\nforce_n = -3\n")
    result = subprocess.run(
        [sys.executable, "-m", "ssvtp.cli", "collect", "--config", str(bad)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2
    assert "rig.stamp.force_n" in result.stderr and "Traceback" not in result.stderr


class _Webhook(BaseHTTPRequestHandler):
    received: ClassVar[list[dict[str, Any]]] = []

    def do_POST(self) -> None:
        length = int(self.headers["Content-Length"])
        type(self).received.append(json.loads(self.rfile.read(length)))
        self.send_response(204)
        self.end_headers()

    def log_message(self, *args: object) -> None:
        pass


def test_webhook_hears_prompts_while_the_robot_waits(
    tmp_path: Path, collects: list[Collect]
) -> None:
    hook = HTTPServer(("127.0.0.1", 0), _Webhook)
    threading.Thread(target=hook.serve_forever, daemon=True).start()
    config = tmp_path / "c.toml"
    config.write_text(
        small_config_text(tmp_path / "data", target=20).replace(
            "auto_reset = true", "auto_reset = false"
        )
        + f'webhook_url = "http://127.0.0.1:{hook.server_address[1]}/hook"\n'
    )
    run = Collect("--config", str(config))
    collects.append(run)
    run.wait_status("state", "awaiting_reset")
    deadline = time.monotonic() + 10
    while not _Webhook.received and time.monotonic() < deadline:
        time.sleep(0.05)
    hook.shutdown()
    assert _Webhook.received, "no webhook call for the reset prompt"
    message = _Webhook.received[0]
    assert message["kind"] == "reset_surface" and "SSVTP rig" in message["text"]
    assert run.stop() == 0


def test_status_stays_answered_under_100_requests_per_second(
    tmp_path: Path, collects: list[Collect]
) -> None:
    run = Collect(
        "--data", str(tmp_path / "data"), "--port", "0", "--target", "100000", "--auto-reset"
    )
    collects.append(run)
    run.wait_status("state", "collecting")
    before = run.status()["acknowledged"]
    answered, failed = 0, 0
    with httpx.Client(timeout=5) as client:
        started = time.monotonic()
        for i in range(300):  # 3 s at 100 requests per second
            time.sleep(max(0.0, started + i / 100 - time.monotonic()))
            try:
                response = client.get(run.url + "api/v1/collector/status")
                answered += response.status_code == 200
            except httpx.HTTPError:
                failed += 1
    after = run.status()["acknowledged"]
    assert failed == 0 and answered == 300
    assert after > before  # collection went on meanwhile (its rate is in ops/bench)
    assert run.stop() == 0


@pytest.mark.browser
@needs_chromium
def test_operator_resets_surfaces_through_the_page(tmp_path: Path, collects: list[Collect]) -> None:
    sync_api = pytest.importorskip("playwright.sync_api")
    expect = sync_api.expect
    expect.set_options(timeout=EXPECT_TIMEOUT_MS)
    config = tmp_path / "c.toml"
    config.write_text(
        small_config_text(tmp_path / "data", target=20).replace(
            "auto_reset = true", "auto_reset = false"
        )
    )
    run = Collect("--config", str(config))
    collects.append(run)
    token = run.read_token()
    with sync_api.sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": 390, "height": 844})  # a phone
        page.goto(run.url)
        # the first surface needs the operator too
        expect(page.locator("#state")).to_have_text("awaiting reset", timeout=20_000)
        expect(page.locator("#prompt")).to_be_visible()
        page.fill("#description", "towel, denim shirt with seams, thread on black cloth")
        page.fill("#objects", "5")
        page.fill("#prompt-token", "")
        page.click("#prompt-confirm")
        expect(page.locator("#prompt-result")).to_contain_text("Refused")
        assert run.status()["state"] == "awaiting_reset"  # the refusal changed nothing

        page.fill("#prompt-token", token)
        page.click("#prompt-confirm")
        # collection runs, the bar moves, and the round's end brings the prompt back
        expect(page.locator("#state")).to_have_text("awaiting reset", timeout=60_000)
        expect(page.locator("#progress")).to_have_attribute("aria-valuenow", "16")
        expect(page.locator("#camera-img")).to_be_visible()
        expect(page.locator("#prompt-title")).to_contain_text("Round 0 is complete")
        # for a person to look at: the page on a phone, waiting for a reset
        page.screenshot(path="/tmp/operator_phone_e2e.png", full_page=True)
        page.fill("#description", "a dress with ruffles and a zipper bag")
        page.click("#prompt-confirm")
        expect(page.locator("#state")).to_have_text("done", timeout=60_000)
        expect(page.locator("#progress")).to_have_attribute("aria-valuenow", "20")
        browser.close()
    assert run.proc.wait(timeout=30) == 0
    rounds = load_index(tmp_path / "data" / SHARD_DIR).rounds
    assert rounds[0].meta.surface.startswith("towel, denim shirt")
    assert rounds[1].meta.surface == "a dress with ruffles and a zipper bag"


def _collect_command(data: Path, *extra: str) -> list[str]:
    return [
        sys.executable,
        "-m",
        "ssvtp.cli",
        "collect",
        "--data",
        str(data),
        "--port",
        "0",
        *extra,
    ]


def test_a_read_only_data_directory_is_one_clear_line(tmp_path: Path) -> None:
    data = tmp_path / "data"
    data.mkdir()
    command = _collect_command(data, "--target", "5", "--auto-reset")
    if os.geteuid() != 0:
        data.chmod(0o555)
    elif shutil.which("unshare"):  # root writes anywhere: mount a tiny read-only tmpfs instead
        mount = f"mount -t tmpfs -o ro,size=1m tmpfs {shlex.quote(str(data))}"
        command = ["unshare", "--mount", "sh", "-c", f"{mount} && exec {shlex.join(command)}"]
    else:
        pytest.skip("running as root without unshare: no read-only directory to be had")
    result = subprocess.run(command, capture_output=True, text=True, timeout=60)
    if "mount:" in result.stderr:
        pytest.skip(f"cannot mount a read-only tmpfs here: {result.stderr.strip()}")
    assert result.returncode == 2, result.stderr
    assert "not writable (Read-only file system)" in result.stderr or "Permission" in result.stderr
    assert "Traceback" not in result.stderr and "disk is nearly full" not in result.stdout
    assert len(result.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("text", ["collector = 5\n", '[collector]\nauto_reset = "yes"\n'])
def test_wrongly_typed_settings_are_refused_in_one_line(tmp_path: Path, text: str) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    result = subprocess.run(
        [*_collect_command(tmp_path / "data"), "--config", str(bad)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2
    (line,) = result.stderr.strip().splitlines()
    assert "collector" in line and "Traceback" not in result.stderr


def test_a_bad_finished_shard_is_a_fault_not_a_crash(
    tmp_path: Path, collects: list[Collect]
) -> None:
    shard_dir = tmp_path / "data" / SHARD_DIR
    shard_dir.mkdir(parents=True)
    (shard_dir / "r0000_p000.mcap").write_bytes(os.urandom(20_000))
    run = Collect("--data", str(tmp_path / "data"), "--port", "0", "--target", "3", "--auto-reset")
    collects.append(run)
    token = run.read_token()
    status = run.wait_status("state", "faulted")
    assert status["prompt"]["fault_code"] == "shard_damaged"
    assert "r0000_p000.mcap" in status["prompt"]["message"]
    confirm = f"{run.url}api/v1/collector/prompts/{status['prompt']['id']}/confirm"
    httpx.post(confirm, headers={"Authorization": f"Bearer {token}"}, timeout=5)
    assert run.proc.wait(timeout=60) == 0
    assert not any("Traceback" in line for line in run.lines)
    assert any("shard r0000_p000.mcap is damaged" in line for line in run.lines)
    assert len(list((shard_dir / QUARANTINE_DIR).iterdir())) == 1
    assert load_index(shard_dir).acknowledged == 3
