"""Publish -> fetch -> identical outputs; tampering refused (API and CLI); never unpickles."""

from __future__ import annotations

import hashlib
import pickle
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from schemas.training import CheckpointManifest, FileEntry
from ssvtp.cli import main as ssvtp_main
from tests.training.conftest import REPO, publish_tiny, subprocess_env, tiny_networks
from training.checkpoint_spec import CheckpointSpecError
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


# --- what a registry serves and publishes ------------------------------------------------------


def test_a_symlink_out_of_a_version_is_never_served(registry_dir: Path, tmp_path: Path) -> None:
    publish_tiny(registry_dir)
    secret = tmp_path / "passwd"
    secret.write_bytes(b"root:x:0:0:root:/root:/bin/bash\n" * 40)
    served = registry_dir / "v0001" / "vision.safetensors"
    served.unlink()
    served.symlink_to(secret)
    registry = Registry(registry_dir)
    with pytest.raises(ChecksumMismatchError, match="not a regular file inside the registry"):
        registry.file_path("v0001", "vision.safetensors")
    with pytest.raises(ChecksumMismatchError, match="symlink"):
        fetch(registry_dir, "v0001", tmp_path / "cache")


def _upload(
    registry: Registry, networks: dict[str, dict[str, torch.Tensor]], **spec: object
) -> str:
    """An upload of ``networks`` whose draft's model spec is changed by ``spec``."""
    import tempfile

    from tests.training.conftest import draft_fields
    from training.registry import write_networks

    staging = Path(tempfile.mkdtemp())
    draft = write_networks(staging, networks, draft_fields("run-x"))
    draft = draft.model_copy(update={"model": draft.model.model_copy(update=spec)})
    upload_id = registry.begin(draft)
    for name in draft.files:
        with (staging / name).open("rb") as stream:
            registry.receive(upload_id, name, stream)
    return upload_id


def test_an_upload_that_does_not_match_its_model_spec_is_not_published(
    registry_dir: Path,
) -> None:
    registry = Registry(registry_dir)
    with pytest.raises(CheckpointSpecError, match="shape"):
        registry.commit(_upload(registry, tiny_networks(), embed_dim=16))
    networks = tiny_networks()
    del networks["vision"]["backbone.fc.bias"]
    with pytest.raises(CheckpointSpecError, match=r"lacks backbone\.fc\.bias"):
        registry.commit(_upload(registry, networks))
    assert registry.versions() == [] and registry.latest() is None


def test_a_draft_without_networks_or_with_embed_dim_0_is_refused(registry_dir: Path) -> None:
    from schemas.training import CheckpointDraft
    from tests.training.conftest import draft_fields

    fields = draft_fields("run-y")
    empty = {"run_id": "run-y", "model": dict(fields.model), "networks": {}, "files": {}}
    with pytest.raises(CheckpointSpecError, match="calls for the networks"):
        Registry(registry_dir).begin(CheckpointDraft.model_validate(empty))
    with pytest.raises(ValueError, match="embed_dim"):
        CheckpointDraft.model_validate({**empty, "model": {**fields.model, "embed_dim": 0}})


def test_a_header_claiming_a_huge_tensor_is_refused(registry_dir: Path, tmp_path: Path) -> None:
    import json
    import struct

    registry = Registry(registry_dir)
    upload_id = _upload(registry, tiny_networks())
    target = registry.upload_dir(upload_id) / "vision.safetensors"
    data = target.read_bytes()
    (length,) = struct.unpack("<Q", data[:8])
    header = json.loads(data[8 : 8 + length])
    name = "backbone.fc.weight"
    header[name]["shape"] = [40 * 1024**3 // 4, 1]  # 40 GB of float32, in a file of kilobytes
    raw = json.dumps(header).encode()
    forged = struct.pack("<Q", len(raw)) + raw + data[8 + length :]
    draft = registry.draft(upload_id)
    digest = hashlib.sha256(forged).hexdigest()
    files = {**draft.files, "vision.safetensors": FileEntry(sha256=digest, size=len(forged))}
    (registry.upload_dir(upload_id) / ".draft.json").write_text(
        draft.model_copy(update={"files": files}).model_dump_json()
    )
    target.write_bytes(forged)
    with pytest.raises(CheckpointSpecError, match=name):
        registry.commit(upload_id)
    assert registry.latest() is None


def test_a_published_version_holds_exactly_its_manifests_files(registry_dir: Path) -> None:
    registry = Registry(registry_dir)
    upload_id = _upload(registry, tiny_networks())
    # a PUT still streaming when the commit comes leaves its part file in the upload
    (registry.upload_dir(upload_id) / ".vision.safetensors.1a2b3c4d.part").write_bytes(b"x" * 999)
    manifest = registry.commit(upload_id)
    held = sorted(p.name for p in (registry_dir / manifest.version).iterdir())
    assert held == sorted([*manifest.files, "manifest.json"])


def test_a_put_that_loses_the_race_with_its_commit_is_a_clear_refusal(registry_dir: Path) -> None:
    import io

    from training.registry import UploadError

    registry = Registry(registry_dir)
    upload_id = _upload(registry, tiny_networks())
    name = "vision.safetensors"

    class CommittedMidway(io.BytesIO):
        """A body whose first read lets the commit of its upload happen, as a racing
        client's would."""

        committed = False

        def read(self, size: int | None = -1) -> bytes:
            if not self.committed:
                self.committed = True
                registry.commit(upload_id)
            return super().read(size)

    late = CommittedMidway((registry.upload_dir(upload_id) / name).read_bytes())
    with pytest.raises(UploadError, match="committed or expired while vision"):
        registry.receive(upload_id, name, late)
    held = sorted(p.name for p in (registry_dir / "v0001").iterdir())
    assert not [n for n in held if n.endswith(".part")]
