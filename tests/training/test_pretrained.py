"""ImageNet initialisation by name: torchvision's weights from the torch cache, offline; no
cache and no network is one clear line and no training; the old ``pretrained_weights`` key."""

from __future__ import annotations

import hashlib
import subprocess
import sys
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import pytest
import torch
import torchvision

from schemas.config import Settings, load_config
from schemas.training import BackboneName, EncoderConfig, RotationConfig, TrainingConfig
from tests.training.conftest import REPO, subprocess_env
from training.models import Encoder
from training.pretrained import WeightsError, imagenet_file, prepare, torch_cache_file
from training.rotation import StackedRotationNet

BACKBONE: BackboneName = (
    "regnet_y_400mf"  # torchvision's smallest RegNet: its state dict saves in a moment
)
WEIGHTS = "RegNet_Y_400MF_Weights.IMAGENET1K_V2"
DEAD_PROXY = "http://127.0.0.1:9"  # nothing listens: every download fails at once


@pytest.fixture
def offline(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Iterator[Path]:
    """An empty torch cache in TORCH_HOME and no way out to the network."""
    home = tmp_path / "torch"
    monkeypatch.setenv("TORCH_HOME", str(home))
    for name in ("HTTPS_PROXY", "https_proxy", "HTTP_PROXY", "http_proxy"):
        monkeypatch.setenv(name, DEAD_PROXY)
    monkeypatch.delenv("NO_PROXY", raising=False)
    monkeypatch.delenv("no_proxy", raising=False)
    urllib.request.install_opener(None)  # urlopen's shared opener reads the proxies when built
    yield home
    monkeypatch.undo()
    urllib.request.install_opener(None)  # ... so the next test's must not keep the dead one


def _cache_imagenet(seed: int = 3) -> tuple[Path, dict[str, torch.Tensor]]:
    """A state dict saved where torchvision's own loader keeps the backbone's ImageNet file."""
    torch.manual_seed(seed)
    state = torchvision.models.regnet_y_400mf(weights=None).state_dict()
    weights = torchvision.models.RegNet_Y_400MF_Weights.DEFAULT
    path = torch_cache_file(weights.url)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(state, path)
    return path, state


def test_imagenet_by_name_loads_the_torch_cache_offline(offline: Path) -> None:
    path, state = _cache_imagenet()
    assert path.parent == offline / "hub" / "checkpoints"  # torch.hub's layout under TORCH_HOME
    assert path.name.startswith("regnet_y_400mf-") and path.suffix == ".pth"
    encoder = Encoder(EncoderConfig(backbone=BACKBONE, pretrained="imagenet"), "vision")
    own = encoder.backbone.state_dict()
    assert torch.equal(own["stem.0.weight"], state["stem.0.weight"])
    assert torch.equal(
        own["trunk_output.block4.block4-0.proj.0.weight"],
        state["trunk_output.block4.block4-0.proj.0.weight"],
    )
    record = encoder.initialisation
    assert record is not None and record.source == "imagenet" and record.name == WEIGHTS
    assert record.file == path.name
    assert record.sha256 == hashlib.sha256(path.read_bytes()).hexdigest()
    # the rotation net too: ImageNet trunk, 6-channel stem made from the ImageNet one
    rotation = StackedRotationNet(RotationConfig(backbone=BACKBONE, bins=9, pretrained="imagenet"))
    stem = rotation.backbone.state_dict()["stem.0.weight"]
    assert torch.allclose(stem[:, :3], state["stem.0.weight"] / 2)
    assert rotation.initialisation is not None and rotation.initialisation.name == WEIGHTS


def test_no_cache_and_no_network_is_a_clear_error(offline: Path) -> None:
    with pytest.raises(WeightsError, match="could not be downloaded") as caught:
        imagenet_file(BACKBONE)
    message = str(caught.value)
    assert str(torch_cache_file(torchvision.models.RegNet_Y_400MF_Weights.DEFAULT.url)) in message
    assert "https://download.pytorch.org/models/regnet_y_400mf-" in message
    with pytest.raises(WeightsError, match="tiny backbone has no ImageNet weights"):
        Encoder(EncoderConfig(backbone="tiny", pretrained="imagenet"), "vision")


def test_train_refuses_at_once_without_the_weights(tmp_path: Path) -> None:
    """``ssvtp train --pretrained imagenet`` with no cached file and no network: one line, exit
    2, before any dataset or run is made; nothing trains from scratch instead."""
    data, registry = tmp_path / "data", tmp_path / "registry"
    (data / "shards").mkdir(parents=True)
    env = subprocess_env()
    env["TORCH_HOME"] = str(tmp_path / "torch")
    for name in ("HTTPS_PROXY", "https_proxy", "HTTP_PROXY", "http_proxy"):
        env[name] = DEAD_PROXY
    env.pop("NO_PROXY", None)
    env.pop("no_proxy", None)
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "ssvtp.cli",
            "train",
            "--data",
            str(data),
            "--registry",
            str(registry),
            "--backbone",
            BACKBONE,
            "--pretrained",
            "imagenet",
        ],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 2
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in run.stderr, run.stderr
    assert WEIGHTS in lines[0] and "TORCH_HOME" in lines[0]
    assert not registry.exists() and not (data / "datasets").exists()
    assert not (data / "training").exists()


def test_networks_a_parent_starts_need_no_imagenet_file(offline: Path) -> None:
    """``ssvtp train --from`` with a config naming ImageNet: the parent's encoders (and its
    rotation network, where it has one) replace those weights, so their file is not asked for;
    a network the parent lacks still is."""
    config = TrainingConfig.model_validate(
        {
            "encoder": {"backbone": BACKBONE, "pretrained": "imagenet"},
            "rotation": {"backbone": BACKBONE, "pretrained": "imagenet"},
        }
    )
    with pytest.raises(WeightsError, match=WEIGHTS):
        prepare(config)
    with pytest.raises(WeightsError, match=WEIGHTS):
        prepare(config, {"vision", "tactile"})  # the rotation network starts from ImageNet
    prepare(config, {"vision", "tactile", "rotation"})
    no_rotation = config.model_copy(
        update={"rotation": config.rotation.model_copy(update={"enabled": False})}
    )
    prepare(no_rotation, {"vision", "tactile"})


def test_pretrained_setting_and_its_old_name() -> None:
    config = TrainingConfig.model_validate(
        {
            "encoder": {"pretrained_weights": "/w/resnet18.pth"},
            "rotation": {"pretrained": "imagenet"},
        }
    )
    assert config.encoder.pretrained == "/w/resnet18.pth"
    assert config.rotation.pretrained == "imagenet"
    assert "pretrained" in config.model_dump()["encoder"]


def test_the_gpu_quality_config_starts_from_imagenet() -> None:
    settings = load_config(Settings, REPO / "ops" / "quality" / "paper_gpu.toml")
    training = settings.training
    assert training.encoder.backbone == training.rotation.backbone == "regnet_y_800mf"
    assert training.encoder.pretrained == training.rotation.pretrained == "imagenet"
    assert training.encoder.input_size == 128 and training.optim.batch_size == 512
