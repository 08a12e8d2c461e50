"""What every request passes first (api.guards) and what the answers say, on real sockets:
the token before the body, body limits, host names, security headers, bounded downloads,
error messages without server paths, and an OpenAPI document that matches the answers."""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

import dataset.archive
from api.app import create_app
from api.checkpoints import checkpoints_router
from api.datasets import dataset_router
from api.server import RunningServer, start_server
from dataset.manifest import Manifest
from dataset.versions import DatasetStore, create_version
from tests.api.conftest import AUTH, TOKEN, Driver, ServerFactory
from tests.dataset.conftest import collect
from tests.training.conftest import publish_tiny


def raw_request(server: RunningServer, head: str, body: bytes = b"") -> socket.socket:
    sock = socket.create_connection(("127.0.0.1", server.port), timeout=10)
    sock.sendall(head.encode() + b"\r\n" + body)
    return sock


def status_of(sock: socket.socket) -> int:
    """The status code of the answer, read within the socket's timeout (raises if none)."""
    line = sock.recv(4096).split(b"\r\n", 1)[0]
    return int(line.split()[1])


# --- the token before the body; body limits ---------------------------------------------------


def test_without_the_token_a_huge_body_is_refused_before_it_is_read(
    server: RunningServer, driver: Driver
) -> None:
    prompt = driver.raise_reset()
    head = (
        f"POST /api/v1/collector/prompts/{prompt.id}/confirm HTTP/1.1\r\nHost: 127.0.0.1\r\n"
        "Content-Type: application/json\r\nContent-Length: 104857600\r\n"
    )
    # not one byte of the 100 MB is sent: an answer can only come from the headers
    with raw_request(server, head) as sock:
        assert status_of(sock) == 401
    with raw_request(server, head.replace("Host:", f"Authorization: Bearer {TOKEN}\r\nHost:")) as s:
        assert status_of(s) == 413


def test_a_streamed_body_is_cut_off_at_the_routes_limit(
    client: httpx.Client, driver: Driver
) -> None:
    prompt = driver.raise_reset()

    def chunks() -> Iterator[bytes]:
        yield b'{"description": "'
        for _ in range(64):
            yield b"x" * 1024
        yield b'"}'

    response = client.post(
        f"/api/v1/collector/prompts/{prompt.id}/confirm",
        content=chunks(),  # no Content-Length: chunked
        headers={**AUTH, "Content-Type": "application/json"},
    )
    assert response.status_code == 413
    ok = client.post(
        f"/api/v1/collector/prompts/{prompt.id}/confirm",
        json={"description": "two towels and a denim shirt"},
        headers=AUTH,
    )
    assert ok.status_code == 202


# --- host names and security headers ----------------------------------------------------------


def test_other_host_names_are_refused_ip_addresses_and_localhost_are_not(
    server: RunningServer, make_server: ServerFactory, board: object
) -> None:
    url = f"{server.url}/api/v1/collector/status"
    assert httpx.get(url, headers={"Host": "attacker.example"}).status_code == 400
    assert httpx.get(url, headers={"Host": f"localhost:{server.port}"}).status_code == 200
    assert httpx.get(url, headers={"Host": f"127.0.0.1:{server.port}"}).status_code == 200
    assert httpx.get(url, headers={"Host": f"[::1]:{server.port}"}).status_code == 200
    named = make_server(board=board, allowed_hosts=["rig.lab.example"])
    named_url = f"{named.url}/api/v1/collector/status"
    assert httpx.get(named_url, headers={"Host": "rig.lab.example:8765"}).status_code == 200
    assert httpx.get(named_url, headers={"Host": "attacker.example"}).status_code == 400


def test_no_page_or_answer_can_be_framed_and_the_page_runs_only_its_own_code(
    client: httpx.Client,
) -> None:
    for path in ("/", "/api/v1/collector/status", "/static/app.js", "/nope"):
        response = client.get(path)
        assert response.headers["x-frame-options"] == "DENY", path
        csp = response.headers["content-security-policy"]
        assert "frame-ancestors 'none'" in csp and "script-src 'self';" in csp, path
        assert response.headers["x-content-type-options"] == "nosniff"


# --- bounded downloads, released on disconnect; ranges; no server paths ----------------------


@pytest.fixture(scope="module")
def served_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    data_dir = collect(tmp_path_factory.mktemp("guarded") / "data", pairs=20)
    create_version(data_dir, test_rounds=[1])
    return data_dir


@pytest.fixture
def mirror(served_dir: Path) -> Iterator[RunningServer]:
    routers = [dataset_router(served_dir, max_downloads=2), checkpoints_router(served_dir / "ck")]
    running = start_server(create_app(token=TOKEN, extra_routers=routers), "127.0.0.1", 0)
    yield running
    running.stop()


def _files_open_under(directory: Path) -> list[str]:
    found = []
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if target.startswith(str(directory)):
            found.append(target)
    return found


def _eventually(predicate: object, timeout: float = 15.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():  # type: ignore[operator]
            return True
        time.sleep(0.05)
    return False


def test_downloads_are_bounded_and_a_dropped_one_holds_nothing(
    mirror: RunningServer, served_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(dataset.archive, "READ_SIZE", 64 * 1024)  # every shard takes many reads
    manifest: Manifest = DatasetStore(served_dir).latest()
    archive = f"/api/v1/datasets/{manifest.id}/archive.tar"
    head = f"GET {archive} HTTP/1.1\r\nHost: 127.0.0.1\r\n"
    slow = [raw_request(mirror, head) for _ in range(2)]  # two clients that read nothing more
    for sock in slow:
        assert status_of(sock) == 200
    busy = httpx.get(mirror.url + archive)
    assert busy.status_code == 503 and busy.headers["retry-after"].isdigit()
    shard = manifest.shards[0].path
    assert httpx.get(f"{mirror.url}/api/v1/datasets/{manifest.id}/files/{shard}").status_code == 503
    for sock in slow:
        sock.close()
    assert _eventually(lambda: not _files_open_under(served_dir)), _files_open_under(served_dir)
    assert _eventually(lambda: httpx.get(mirror.url + archive).status_code == 200)


def test_a_range_with_a_5000_digit_end_is_416(mirror: RunningServer, served_dir: Path) -> None:
    manifest = DatasetStore(served_dir).latest()
    base = f"{mirror.url}/api/v1/datasets/{manifest.id}"
    huge = {"Range": "bytes=0-" + "9" * 5000}
    assert httpx.get(f"{base}/files/{manifest.shards[0].path}", headers=huge).status_code == 416
    assert httpx.get(f"{base}/archive.tar", headers=huge).status_code == 416


def test_error_answers_name_the_version_never_a_server_path(
    make_server: ServerFactory, tmp_path: Path
) -> None:
    root = tmp_path / "registry"
    publish_tiny(root)
    data_dir = tmp_path / "data"
    version = data_dir / "datasets" / "0123456789abcdef"
    version.mkdir(parents=True)
    (version / "manifest.json").write_text("{not json")
    server = make_server(extra_routers=[checkpoints_router(root), dataset_router(data_dir)])
    answers = [
        httpx.get(f"{server.url}/api/v1/checkpoints/v0042"),
        httpx.get(f"{server.url}/api/v1/checkpoints/v0001/files/nope.safetensors"),
        httpx.get(f"{server.url}/api/v1/datasets/0123456789abcdef"),
    ]
    (root / "v0001" / "vision.safetensors").write_bytes(b"\x80not safetensors")
    answers.append(httpx.get(f"{server.url}/api/v1/checkpoints/v0001/files/vision.safetensors"))
    assert [a.status_code for a in answers] == [404, 404, 500, 500]
    for answer in answers:
        assert str(tmp_path) not in answer.text, answer.text
        assert answer.json()["detail"]


# --- OpenAPI ----------------------------------------------------------------------------------


def test_openapi_matches_the_answers(
    make_server: ServerFactory, board: object, tmp_path: Path
) -> None:
    server = make_server(
        board=board,
        extra_routers=[dataset_router(tmp_path), checkpoints_router(tmp_path / "ck")],
    )
    document = httpx.get(f"{server.url}/openapi.json").json()
    schemas = document["components"]["schemas"]
    assert "HTTPValidationError" not in schemas and "ValidationProblem" in schemas
    paths = document["paths"]
    for path, methods in paths.items():
        for method, operation in methods.items():
            answers = operation["responses"]
            if "422" in answers:
                ref = answers["422"]["content"]["application/json"]["schema"]["$ref"]
                assert ref.endswith("/ValidationProblem"), (path, method)
            assert "400" in answers, (path, method)
            if method in ("post", "put"):
                assert {"401", "413"} <= set(answers), (path, method)
    shard = paths["/api/v1/datasets/{version}/files/{path}"]["get"]["responses"]
    assert "application/octet-stream" in shard["200"]["content"] and "404" in shard
    archive = paths["/api/v1/datasets/{version}/archive.tar"]["get"]["responses"]
    assert "application/x-tar" in archive["200"]["content"] and "503" in archive
    assert "404" in paths["/api/v1/datasets/{version}"]["get"]["responses"]
    checkpoint_file = paths["/api/v1/checkpoints/{version}/files/{name}"]["get"]["responses"]
    assert "application/octet-stream" in checkpoint_file["200"]["content"]
    ids = [op["operationId"] for methods in paths.values() for op in methods.values()]
    assert len(ids) == len(set(ids))
