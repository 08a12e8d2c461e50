"""Checkpoint routes on a real uvicorn server: list, manifest, files, token-guarded publish, and
fetch over the URL with sha256 verification."""

from __future__ import annotations

import hashlib
from pathlib import Path

import httpx
import pytest
import torch

from api.checkpoints import checkpoints_router
from api.server import RunningServer
from ssvtp.cli import main as ssvtp_main
from tests.api.conftest import AUTH, TOKEN, ServerFactory
from tests.training.conftest import draft_fields, publish_tiny, tiny_networks
from training.loader import load_checkpoint
from training.registry import ChecksumMismatchError, RegistryError, fetch, publish, write_networks

API = "/api/v1/checkpoints"


@pytest.fixture
def root(tmp_path: Path) -> Path:
    return tmp_path / "registry"


@pytest.fixture
def server(make_server: ServerFactory, root: Path) -> RunningServer:
    publish_tiny(root, "run-a")
    return make_server(extra_routers=[checkpoints_router(root)])


@pytest.fixture
def client(server: RunningServer) -> httpx.Client:
    return httpx.Client(base_url=server.url, timeout=10.0)


def test_list_manifest_and_file_routes(client: httpx.Client, root: Path) -> None:
    listing = client.get(API).json()
    assert listing["latest"] == "v0001"
    assert [v["version"] for v in listing["versions"]] == ["v0001"]
    manifest = client.get(f"{API}/latest").json()
    assert manifest["version"] == "v0001" and manifest["run_id"] == "run-a"
    assert client.get(f"{API}/v0001").json() == manifest
    entry = manifest["files"]["vision.safetensors"]
    response = client.get(f"{API}/v0001/files/vision.safetensors")
    assert response.status_code == 200
    assert response.headers["etag"] == f'"{entry["sha256"]}"'
    assert hashlib.sha256(response.content).hexdigest() == entry["sha256"]
    assert len(response.content) == entry["size"]
    assert response.content == (root / "v0001" / "vision.safetensors").read_bytes()


def test_unknown_versions_and_files_are_404(client: httpx.Client) -> None:
    assert client.get(f"{API}/v0042").status_code == 404
    assert client.get(f"{API}/..%2F..%2Fetc").status_code == 404
    assert client.get(f"{API}/v0001/files/manifest.json").status_code == 404
    assert client.get(f"{API}/v0001/files/..%2Fv0001%2Fmanifest.json").status_code == 404


def test_publishing_needs_the_operator_token(
    client: httpx.Client, root: Path, tmp_path: Path
) -> None:
    draft = write_networks(tmp_path, tiny_networks(1), draft_fields("run-b"))
    body = draft.model_dump(mode="json")
    assert client.post(f"{API}/uploads", json=body).status_code == 401
    wrong = {"Authorization": "Bearer nope"}
    assert client.post(f"{API}/uploads", json=body, headers=wrong).status_code == 401
    assert (
        client.put(
            f"{API}/uploads/0123456789abcdef/files/vision.safetensors", content=b"x"
        ).status_code
        == 401
    )
    assert client.post(f"{API}/uploads/0123456789abcdef/commit").status_code == 401
    assert client.get(API).json()["latest"] == "v0001"


def test_publish_with_the_token_adds_a_version_and_moves_latest(
    server: RunningServer, client: httpx.Client, tmp_path: Path
) -> None:
    with pytest.raises(RegistryError, match="401"):
        publish(server.url, tiny_networks(1), draft_fields("run-b"), token="wrong")
    manifest = publish(server.url, tiny_networks(1), draft_fields("run-b"), token=TOKEN)
    assert manifest.version == "v0002"
    listing = client.get(API).json()
    assert listing["latest"] == "v0002"
    assert [v["version"] for v in listing["versions"]] == ["v0001", "v0002"]
    # the same run again: no new version
    assert (
        publish(server.url, tiny_networks(1), draft_fields("run-b"), token=TOKEN).version == "v0002"
    )
    # and what was uploaded is what comes back
    loaded = load_checkpoint(server.url, "latest", tmp_path / "cache")
    from tests.training.test_registry import _encoder_with

    x = torch.rand(3, 1, 32, 32)
    with torch.no_grad():
        assert torch.equal(loaded.vision(x), _encoder_with(tiny_networks(1)["vision"], "vision")(x))


def test_the_server_verifies_each_upload(client: httpx.Client, tmp_path: Path) -> None:
    draft = write_networks(tmp_path, tiny_networks(1), draft_fields("run-c"))
    started = client.post(f"{API}/uploads", json=draft.model_dump(mode="json"), headers=AUTH)
    assert started.status_code == 201
    upload = started.json()["upload_id"]
    good = (tmp_path / "vision.safetensors").read_bytes()
    altered = good[:-1] + bytes([good[-1] ^ 1])
    put = client.put(
        f"{API}/uploads/{upload}/files/vision.safetensors", content=altered, headers=AUTH
    )
    assert put.status_code == 422 and "sha256 mismatch" in put.json()["detail"]
    too_big = client.put(
        f"{API}/uploads/{upload}/files/vision.safetensors", content=good + b"extra", headers=AUTH
    )
    assert too_big.status_code == 413
    commit = client.post(f"{API}/uploads/{upload}/commit", headers=AUTH)
    assert commit.status_code == 422 and "lacks" in commit.json()["detail"]
    for name in draft.files:
        content = (tmp_path / name).read_bytes()
        ok = client.put(f"{API}/uploads/{upload}/files/{name}", content=content, headers=AUTH)
        assert ok.status_code == 200, ok.text
    assert client.post(f"{API}/uploads/{upload}/commit", headers=AUTH).json()["version"] == "v0002"
    assert client.post(f"{API}/uploads/{upload}/commit", headers=AUTH).status_code == 404


def test_fetch_over_the_url_verifies_sha256(
    server: RunningServer, root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    fetched = fetch(server.url, "latest", tmp_path / "cache")
    assert fetched.manifest.version == "v0001" and not fetched.from_cache
    assert fetch(server.url + API, "v0001", tmp_path / "cache").from_cache
    path = root / "v0001" / "tactile.safetensors"
    data = bytearray(path.read_bytes())
    data[-1] ^= 1
    path.write_bytes(bytes(data))
    with pytest.raises(ChecksumMismatchError, match=r"tactile\.safetensors.*sha256 mismatch"):
        fetch(server.url, "v0001", tmp_path / "fresh-cache")
    code = ssvtp_main(
        [
            "checkpoints",
            "fetch",
            "latest",
            "--registry",
            server.url,
            "--cache",
            str(tmp_path / "cli-cache"),
        ]
    )
    assert code != 0
    assert "sha256 mismatch" in capsys.readouterr().err
    assert ssvtp_main(["checkpoints", "list", "--registry", server.url]) == 0
    assert "v0001 (latest)" in capsys.readouterr().out
