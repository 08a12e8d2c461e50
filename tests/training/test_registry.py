"""Publish -> fetch -> identical outputs; tampering refused (API and CLI); never unpickles."""

from __future__ import annotations

import pickle
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from schemas.training import CheckpointManifest
from ssvtp.cli import main as ssvtp_main
from tests.training.conftest import REPO, publish_tiny, subprocess_env, tiny_networks
from training.loader import load_checkpoint
from training.models import Encoder
from training.registry import (
    ChecksumMismatchError,
    Registry,
    VersionNotFoundError,
    fetch,
    list_versions,
)


def test_publish_makes_numbered_versions_and_moves_latest(registry_dir: Path) -> None:
    first = publish_tiny(registry_dir, "run-a", seed=0)
    second = publish_tiny(registry_dir, "run-b", seed=1)
    assert (first.version, second.version) == ("v0001", "v0002")
    assert (registry_dir / "latest").read_text() == "v0002\n"
    assert sorted(p.name for p in (registry_dir / "v0002").iterdir()) == [
        "manifest.json",
        "rotation.safetensors",
        "tactile.safetensors",
        "vision.safetensors",
    ]
    manifest = CheckpointManifest.model_validate_json(
        (registry_dir / "v0002/manifest.json").read_text()
    )
    assert manifest.dataset.version == "ds-test" and manifest.dataset.shards[0].path == "r001.mcap"
    assert manifest.training_config["encoder"]["backbone"] == "tiny"
    assert set(manifest.files) == {
        "vision.safetensors",
        "tactile.safetensors",
        "rotation.safetensors",
    }
    assert all(len(f.sha256) == 64 and f.size > 0 for f in manifest.files.values())
    listing = list_versions(registry_dir)
    assert listing.latest == "v0002" and [v.version for v in listing.versions] == ["v0001", "v0002"]
    assert not list((registry_dir / ".uploads").iterdir())  # staging cleaned up


def test_publishing_the_same_run_twice_is_a_no_op(registry_dir: Path) -> None:
    first = publish_tiny(registry_dir, "run-a")
    again = publish_tiny(registry_dir, "run-a")
    assert again.version == first.version == "v0001"
    assert Registry(registry_dir).versions() == ["v0001"]


def test_publish_fetch_load_gives_identical_outputs(registry_dir: Path, tmp_path: Path) -> None:
    manifest = publish_tiny(registry_dir)
    networks = tiny_networks(0)
    loaded = load_checkpoint(registry_dir, "latest", cache_dir=tmp_path / "cache")
    assert loaded.manifest.version == manifest.version
    assert loaded.path.is_relative_to(tmp_path / "cache")
    x = torch.rand(5, 1, 32, 32)
    original = _encoder_with(networks["vision"], "vision")
    with torch.no_grad():
        assert torch.equal(loaded.vision(x), original(x))
        y = torch.rand(5, 3, 32, 32)
        assert torch.equal(loaded.tactile(y), _encoder_with(networks["tactile"], "tactile")(y))
    assert loaded.rotation is not None
    again = fetch(registry_dir, "v0001", tmp_path / "cache")
    assert again.from_cache


def _encoder_with(state: dict[str, torch.Tensor], modality: str) -> Encoder:
    from tests.training.conftest import tiny_config

    encoder = Encoder(tiny_config().encoder, modality, init_weights=False)
    encoder.load_state_dict(state)
    return encoder.eval()


def _tamper(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[-1] ^= 0x01  # one bit of one weight: same size, other sha256
    path.write_bytes(bytes(data))


def test_a_tampered_file_is_refused_by_the_api(registry_dir: Path, tmp_path: Path) -> None:
    publish_tiny(registry_dir)
    _tamper(registry_dir / "v0001" / "tactile.safetensors")
    cache = tmp_path / "cache"
    with pytest.raises(ChecksumMismatchError, match=r"tactile\.safetensors.*sha256 mismatch"):
        fetch(registry_dir, "latest", cache)
    with pytest.raises(ChecksumMismatchError):
        load_checkpoint(registry_dir, "v0001", cache)
    assert not list(cache.rglob("*.safetensors"))  # nothing unverified left in the cache


def test_a_file_of_another_size_is_refused(registry_dir: Path, tmp_path: Path) -> None:
    publish_tiny(registry_dir)
    path = registry_dir / "v0001" / "vision.safetensors"
    path.write_bytes(path.read_bytes() + b"\0")
    with pytest.raises(ChecksumMismatchError, match="size mismatch"):
        fetch(registry_dir, "v0001", tmp_path / "cache")


def test_a_damaged_cache_copy_is_fetched_again(registry_dir: Path, tmp_path: Path) -> None:
    publish_tiny(registry_dir)
    first = fetch(registry_dir, "v0001", tmp_path / "cache")
    _tamper(first.path / "vision.safetensors")
    again = fetch(registry_dir, "v0001", tmp_path / "cache")
    assert not again.from_cache
    load_checkpoint(registry_dir, "v0001", tmp_path / "cache")  # verifies again: passes


def test_cli_fetch_exits_non_zero_with_a_clear_message_on_tampering(
    registry_dir: Path, tmp_path: Path
) -> None:
    publish_tiny(registry_dir)
    cache = tmp_path / "cache"
    ok = subprocess.run(
        [
            sys.executable,
            "-m",
            "ssvtp.cli",
            "checkpoints",
            "fetch",
            "latest",
            "--registry",
            str(registry_dir),
            "--cache",
            str(cache),
        ],
        capture_output=True,
        text=True,
        cwd=REPO,
        env=subprocess_env(),
        timeout=120,
    )
    assert ok.returncode == 0, ok.stderr
    assert "v0001: fetched and verified (3 files)" in ok.stdout
    _tamper(registry_dir / "v0001" / "rotation.safetensors")
    bad = subprocess.run(
        [
            sys.executable,
            "-m",
            "ssvtp.cli",
            "checkpoints",
            "fetch",
            "v0001",
            "--registry",
            str(registry_dir),
            "--cache",
            str(tmp_path / "other-cache"),
        ],
        capture_output=True,
        text=True,
        cwd=REPO,
        env=subprocess_env(),
        timeout=120,
    )
    assert bad.returncode != 0
    assert "rotation.safetensors" in bad.stderr and "sha256 mismatch" in bad.stderr
    assert "Traceback" not in bad.stderr


def test_cli_list_and_missing_versions(
    registry_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    publish_tiny(registry_dir)
    assert ssvtp_main(["checkpoints", "list", "--registry", str(registry_dir)]) == 0
    assert "v0001 (latest)" in capsys.readouterr().out
    assert ssvtp_main(["checkpoints", "list", "--registry", str(registry_dir), "--json"]) == 0
    assert '"latest": "v0001"' in capsys.readouterr().out
    code = ssvtp_main(
        [
            "checkpoints",
            "fetch",
            "v0009",
            "--registry",
            str(registry_dir),
            "--cache",
            str(tmp_path / "c"),
        ]
    )
    assert code == 2 and "no version 'v0009'" in capsys.readouterr().err
    empty = tmp_path / "empty-registry"
    empty.mkdir()
    with pytest.raises(VersionNotFoundError, match="no published version"):
        fetch(empty, "latest", tmp_path / "c")


def test_loading_never_unpickles(
    registry_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    publish_tiny(registry_dir)

    def forbidden(*args: object, **kwargs: object) -> None:
        raise AssertionError("a checkpoint load reached the unpickler")

    class NoUnpickler:
        def __init__(self, *args: object, **kwargs: object) -> None:
            forbidden()

    monkeypatch.setattr(pickle, "load", forbidden)
    monkeypatch.setattr(pickle, "loads", forbidden)
    monkeypatch.setattr(pickle, "Unpickler", NoUnpickler)
    monkeypatch.setattr(torch, "load", forbidden)
    loaded = load_checkpoint(registry_dir, "latest", tmp_path / "cache")
    assert loaded.vision(torch.rand(1, 1, 32, 32)).shape == (1, 8)


def test_a_pickle_in_place_of_a_network_is_refused(registry_dir: Path, tmp_path: Path) -> None:
    """Even with a manifest rewritten to match it: the file is still not safetensors."""
    manifest = publish_tiny(registry_dir)
    marker = tmp_path / "code-ran"
    from tests.training.test_checkpoint_io import Exploit
    from training.checkpoint_io import CheckpointFormatError, sha256_file

    path = registry_dir / "v0001" / "vision.safetensors"
    torch.save({"w": Exploit(marker)}, path)
    digest, size = sha256_file(path)
    files = dict(manifest.files)
    files["vision.safetensors"] = files["vision.safetensors"].model_copy(
        update={"sha256": digest, "size": size}
    )
    (registry_dir / "v0001" / "manifest.json").write_text(
        manifest.model_copy(update={"files": files}).model_dump_json()
    )
    with pytest.raises(CheckpointFormatError, match="pickle"):
        load_checkpoint(registry_dir, "v0001", tmp_path / "cache")
    assert not marker.exists()
