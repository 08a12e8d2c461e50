"""Dataset routes and the download client against a real uvicorn server on 127.0.0.1."""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tarfile
import threading
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from api.app import create_app
from api.datasets import dataset_router, parse_ranges
from api.server import RunningServer, start_server
from dataset.download import download_version
from dataset.errors import IntegrityError
from dataset.manifest import Manifest, ShardEntry, manifest_bytes, sha256_file, version_id
from dataset.versions import DatasetStore, create_version, verify_version
from tests.dataset.conftest import collect, flip_byte

TOKEN = "test-operator-token-123"


@pytest.fixture(scope="module")
def served_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    data_dir = collect(tmp_path_factory.mktemp("served") / "data", pairs=20)
    create_version(data_dir, test_rounds=[1])
    (data_dir / "operator_token").write_text(TOKEN + "\n")  # a secret next to the shards
    return data_dir


@pytest.fixture(scope="module")
def manifest(served_dir: Path) -> Manifest:
    return DatasetStore(served_dir).latest()


def _serve(data_dir: Path) -> RunningServer:
    app = create_app(token=TOKEN, extra_routers=[dataset_router(data_dir)])
    return start_server(app, "127.0.0.1", 0)


@pytest.fixture(scope="module")
def server(served_dir: Path) -> Iterator[RunningServer]:
    running = _serve(served_dir)
    yield running
    running.stop()


@pytest.fixture
def client(server: RunningServer) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=f"{server.url}/api/v1/datasets", timeout=10.0) as http:
        yield http


def _file_url(manifest: Manifest, entry: ShardEntry) -> str:
    return f"/{manifest.id}/files/{entry.path}"


def test_list_and_manifest(client: httpx.Client, manifest: Manifest, server: RunningServer) -> None:
    listed = httpx.get(f"{server.url}/api/v1/datasets").json()
    assert [v["id"] for v in listed] == [manifest.id]
    assert listed[0]["samples"] == 20 and listed[0]["test_rounds"] == [1]
    got = client.get(f"/{manifest.id}")
    assert got.status_code == 200
    assert Manifest.model_validate(got.json()) == manifest
    assert client.get("/latest").json()["id"] == manifest.id


def test_whole_shard_with_strong_etag(
    client: httpx.Client, manifest: Manifest, served_dir: Path
) -> None:
    entry = manifest.shards[0]
    response = client.get(_file_url(manifest, entry))
    assert response.status_code == 200
    assert response.content == (served_dir / entry.path).read_bytes()
    assert response.headers["etag"] == f'"{entry.sha256}"'
    assert response.headers["accept-ranges"] == "bytes"
    assert int(response.headers["content-length"]) == entry.bytes
    head = client.head(_file_url(manifest, entry))
    assert head.status_code == 200 and head.content == b""


def test_ranges(client: httpx.Client, manifest: Manifest, served_dir: Path) -> None:
    entry = manifest.shards[0]
    data = (served_dir / entry.path).read_bytes()
    size = len(data)
    url = _file_url(manifest, entry)
    for header, expected in (
        ("bytes=0-99", data[:100]),
        ("bytes=100-", data[100:]),  # resume from byte 100
        ("bytes=-50", data[-50:]),
        (f"bytes={size - 10}-{size + 500}", data[-10:]),  # a last byte past the end is clipped
    ):
        response = client.get(url, headers={"Range": header})
        assert response.status_code == 206, header
        assert response.content == expected, header
        assert response.headers["content-range"].endswith(f"/{size}")
    first = client.get(url, headers={"Range": "bytes=0-999"}).content
    rest = client.get(url, headers={"Range": "bytes=1000-"}).content
    assert first + rest == data  # a resumed download is whole
    multi = client.get(url, headers={"Range": "bytes=0-9,200-209"})
    assert multi.status_code == 206
    assert multi.headers["content-type"].startswith("multipart/byteranges")
    assert data[:10] in multi.content and data[200:210] in multi.content
    for bad in (f"bytes={size}-", "bytes=500-100", "bytes=abc", "items=0-5", "bytes=-0", "bytes="):
        response = client.get(url, headers={"Range": bad})
        assert response.status_code == 416, bad
        assert response.headers["content-range"] == f"bytes */{size}"
    # If-Range with another validator: the whole file, not a wrong piece
    stale = client.get(url, headers={"Range": "bytes=0-9", "If-Range": '"somethingelse"'})
    assert stale.status_code == 200 and stale.content == data


def test_parse_ranges_edges() -> None:
    assert parse_ranges("bytes=0-0", 10) == [(0, 1)]
    assert parse_ranges("bytes= 2 - 3 , 5-", 10) == [(2, 4), (5, 10)]
    assert parse_ranges("bytes=-20", 10) == [(0, 10)]
    assert parse_ranges("bytes=10-", 10) is None
    assert parse_ranges("bytes=1-2,x", 10) is None


def test_if_none_match_gives_304(client: httpx.Client, manifest: Manifest) -> None:
    entry = manifest.shards[1]
    url = _file_url(manifest, entry)
    assert client.get(url, headers={"If-None-Match": entry.etag}).status_code == 304
    assert client.get(url, headers={"If-None-Match": f"W/{entry.etag}"}).status_code == 304
    assert client.get(url, headers={"If-None-Match": '"other", ' + entry.etag}).status_code == 304
    assert client.get(url, headers={"If-None-Match": '"other"'}).status_code == 200


def _raw_get(server: RunningServer, target: str) -> int:
    """Send the request target exactly as written (clients normalise '..' away)."""
    with socket.create_connection(("127.0.0.1", server.port), timeout=5) as sock:
        sock.sendall(
            f"GET {target} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n".encode()
        )
        reply = b""
        while chunk := sock.recv(65536):
            reply += chunk
    match = re.match(rb"HTTP/1\.1 (\d+)", reply)
    assert match, reply[:100]
    assert TOKEN.encode() not in reply
    return int(match.group(1))


def test_traversal_and_unknown_names_are_404(
    server: RunningServer, manifest: Manifest, client: httpx.Client
) -> None:
    base = f"/api/v1/datasets/{manifest.id}/files"
    for target in (
        f"{base}/../../operator_token",
        f"{base}/..%2f..%2foperator_token",
        f"{base}/%2e%2e/%2e%2e/operator_token",
        f"{base}/shards/../operator_token",
        f"{base}//etc/passwd",
        f"{base}/%2Fetc%2Fpasswd",
        f"{base}/operator_token",
        f"{base}/shards/r9999_p000.mcap",
        f"{base}/datasets/{manifest.id}/manifest.json",
        f"/api/v1/datasets/{'0' * 16}/files/{manifest.shards[0].path}",
        f"/api/v1/datasets/..%2f..%2f/files/{manifest.shards[0].path}",
        f"/api/v1/datasets/{'0' * 16}",
        "/api/v1/datasets/not-an-id/archive.tar",
    ):
        assert _raw_get(server, target) == 404, target
    assert client.get(f"/{manifest.id}/files/").status_code == 404


def test_a_manifest_entry_that_leads_outside_is_not_served(
    served_dir: Path, tmp_path: Path
) -> None:
    data_dir = tmp_path / "data"
    shutil.copytree(served_dir / "shards", data_dir / "shards")
    secret = tmp_path / "secret.mcap"
    secret.write_bytes(b"outside the data directory")
    (data_dir / "shards" / "evil.mcap").symlink_to(secret)
    base = DatasetStore(served_dir).latest()
    evil = ShardEntry(
        path="shards/evil.mcap", sha256=sha256_file(secret), bytes=26, samples=0, rounds=[]
    )
    document = base.model_copy(update={"shards": [*base.shards, evil]})
    manifest = document.model_copy(update={"id": version_id(document.model_dump(mode="json"))})
    (data_dir / "datasets" / manifest.id).mkdir(parents=True)
    (data_dir / "datasets" / manifest.id / "manifest.json").write_bytes(manifest_bytes(manifest))
    running = _serve(data_dir)
    try:
        url = f"{running.url}/api/v1/datasets/{manifest.id}/files/shards/evil.mcap"
        assert httpx.get(url).status_code == 404
        ok = f"{running.url}/api/v1/datasets/{manifest.id}/files/{base.shards[0].path}"
        assert httpx.get(ok).status_code == 200
    finally:
        running.stop()


def test_streamed_archive(client: httpx.Client, manifest: Manifest, served_dir: Path) -> None:
    url = f"/{manifest.id}/archive.tar"
    head = client.head(url)
    size = int(head.headers["content-length"])
    with client.stream("GET", url) as response:
        assert response.status_code == 200
        assert int(response.headers["content-length"]) == size
        body = b"".join(response.iter_bytes())
    assert len(body) == size
    root = f"ssvtp-dataset-{manifest.id}"
    with tarfile.open(fileobj=io.BytesIO(body)) as tar:
        names = tar.getnames()
        assert names[0] == f"{root}/datasets/{manifest.id}/manifest.json"
        for entry in manifest.shards:
            member = tar.extractfile(f"{root}/{entry.path}")
            assert member is not None
            assert member.read() == (served_dir / entry.path).read_bytes()
        extracted = tar.extractfile(names[0])
        assert extracted is not None
        assert Manifest.model_validate(json.loads(extracted.read())) == manifest
    # deterministic bytes, so an interrupted archive download resumes
    tail = client.get(url, headers={"Range": f"bytes={size // 3}-"})
    assert tail.status_code == 206 and body[: size // 3] + tail.content == body
    assert client.get(url, headers={"Range": f"bytes={size}-"}).status_code == 416
    assert client.get(url, headers={"If-None-Match": head.headers["etag"]}).status_code == 304


# --- the client -------------------------------------------------------------------------------


def test_download_verify_and_skip(
    server: RunningServer, manifest: Manifest, tmp_path: Path
) -> None:
    target = tmp_path / "mirror"
    report = download_version(f"{server.url}/api/v1/datasets/{manifest.id}", target)
    assert report.version == manifest.id and report.fetched_bytes == manifest.total_bytes
    store = DatasetStore(target)
    assert store.load(manifest.id) == manifest
    assert verify_version(store, manifest).ok
    again = download_version(server.url, target)  # the server's latest: the same version
    assert again.fetched_bytes == 0 and all(s.skipped for s in again.shards)


def test_interrupted_download_resumes_and_verifies(
    server: RunningServer, manifest: Manifest, served_dir: Path, tmp_path: Path
) -> None:
    target = tmp_path / "mirror"
    entry = manifest.shards[0]
    data = (served_dir / entry.path).read_bytes()
    part = target / (entry.path + ".part")
    part.parent.mkdir(parents=True)
    part.write_bytes(data[: len(data) // 2])  # what a killed download left behind
    report = download_version(f"{server.url}/api/v1/datasets/{manifest.id}", target)
    first = report.shards[0]
    assert first.resumed_from == len(data) // 2
    assert first.fetched_bytes == len(data) - len(data) // 2
    assert (target / entry.path).read_bytes() == data and not part.exists()


def test_a_flipped_byte_in_a_partial_file_is_caught(
    server: RunningServer, manifest: Manifest, served_dir: Path, tmp_path: Path
) -> None:
    target = tmp_path / "mirror"
    entry = manifest.shards[0]
    data = bytearray((served_dir / entry.path).read_bytes()[:5000])
    data[1234] ^= 0x01
    part = target / (entry.path + ".part")
    part.parent.mkdir(parents=True)
    part.write_bytes(bytes(data))
    with pytest.raises(IntegrityError, match="sha256"):
        download_version(f"{server.url}/api/v1/datasets/{manifest.id}", target)
    assert not part.exists() and not (target / entry.path).exists()
    assert download_version(server.url, target).version == manifest.id  # a rerun recovers


def test_a_flipped_byte_on_the_server_is_caught_by_the_client(
    served_dir: Path, manifest: Manifest, tmp_path: Path
) -> None:
    data_dir = tmp_path / "data"
    shutil.copytree(served_dir, data_dir)
    shard = data_dir / manifest.shards[1].path
    flip_byte(shard, shard.stat().st_size // 2)  # same size: the server cannot tell
    running = _serve(data_dir)
    try:
        with pytest.raises(IntegrityError, match=manifest.shards[1].path):
            download_version(running.url, tmp_path / "mirror")
    finally:
        running.stop()


class CuttingProxy:
    """A TCP proxy that ends its first connection after ``cut_after`` response bytes."""

    def __init__(self, upstream_port: int, cut_after: int) -> None:
        self.upstream_port = upstream_port
        self.cut_after = cut_after
        self.connections = 0
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.port = self.listener.getsockname()[1]
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                conn, _ = self.listener.accept()
            except OSError:
                return
            self.connections += 1
            limit = self.cut_after if self.connections == 1 else None
            threading.Thread(target=self._handle, args=(conn, limit), daemon=True).start()

    def _handle(self, conn: socket.socket, limit: int | None) -> None:
        upstream = socket.create_connection(("127.0.0.1", self.upstream_port))

        def pump_up() -> None:
            try:
                while data := conn.recv(65536):
                    upstream.sendall(data)
            except OSError:
                pass

        threading.Thread(target=pump_up, daemon=True).start()
        sent = 0
        try:
            while data := upstream.recv(65536):
                if limit is not None and sent + len(data) > limit:
                    conn.sendall(data[: limit - sent])
                    break
                conn.sendall(data)
                sent += len(data)
        except OSError:
            pass
        finally:
            # shutdown, not just close: a recv blocked in pump_up keeps a closed fd alive
            for end in (conn, upstream):
                with contextlib.suppress(OSError):
                    end.shutdown(socket.SHUT_RDWR)
                end.close()

    def close(self) -> None:
        self.listener.close()


def test_a_dropped_connection_is_resumed_with_range(
    server: RunningServer, manifest: Manifest, served_dir: Path, tmp_path: Path
) -> None:
    # the first connection carries the manifest and ends inside the first shard
    proxy = CuttingProxy(server.port, cut_after=200_000)
    try:
        report = download_version(f"http://127.0.0.1:{proxy.port}", tmp_path / "mirror")
    finally:
        proxy.close()
    first = report.shards[0]
    assert first.attempts >= 2 and proxy.connections >= 2
    assert first.fetched_bytes == manifest.shards[0].bytes  # nothing fetched twice
    entry = manifest.shards[0]
    assert (tmp_path / "mirror" / entry.path).read_bytes() == (served_dir / entry.path).read_bytes()


def test_ssvtp_serve_command(served_dir: Path, tmp_path: Path, manifest: Manifest) -> None:
    data_dir = tmp_path / "data"
    shutil.copytree(served_dir, data_dir)
    process = subprocess.Popen(
        [sys.executable, "-m", "ssvtp.cli", "serve", "--data", str(data_dir), "--port", "0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        assert process.stdout is not None
        line = process.stdout.readline()
        match = re.search(r"(http://127\.0\.0\.1:\d+)/api/v1/datasets", line)
        assert match, line
        listed = httpx.get(f"{match.group(1)}/api/v1/datasets", timeout=10).json()
        assert [v["id"] for v in listed] == [manifest.id]
    finally:
        process.send_signal(signal.SIGTERM)
        # it stops in about 2 s; the margin is for a loaded machine (once past 20 s there)
        assert process.wait(timeout=60) == 0
