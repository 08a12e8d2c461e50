"""Encoders: output shape and norm, backbones by name, ImageNet weights from a local file."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import torch
import torchvision
from safetensors.torch import save_file

from schemas.errors import SsvtpError
from schemas.training import BackboneName, EncoderConfig
from training import models
from training.models import Encoder, build_backbone
from training.pretrained import WeightsError


def test_tiny_encoders_give_unit_vectors_of_size_d() -> None:
    config = EncoderConfig(backbone="tiny", embed_dim=8, input_size=32)
    vision, tactile = models.build_encoders(config)
    v = vision(torch.rand(4, 1, 32, 32))  # grayscale in, replicated inside
    t = tactile(torch.rand(4, 3, 32, 32))
    assert v.shape == t.shape == (4, 8)
    assert torch.allclose(v.norm(dim=1), torch.ones(4), atol=1e-5)
    assert torch.allclose(t.norm(dim=1), torch.ones(4), atol=1e-5)


def test_views_of_another_size_are_embedded_in_the_same_call_and_appended() -> None:
    _, tactile = models.build_encoders(EncoderConfig(backbone="tiny", embed_dim=8, input_size=32))
    tactile.eval()  # batch norm by its running statistics: each view's embedding is its own
    first, second = torch.rand(4, 3, 32, 32), torch.rand(4, 3, 21, 21)
    both = tactile(first, second)
    assert both.shape == (8, 8)
    assert torch.allclose(both[:4], tactile(first), atol=1e-6)
    assert torch.allclose(both[4:], tactile(second), atol=1e-6)


@pytest.mark.parametrize("backbone", ["tiny", "resnet10_narrow"])
def test_pooled_features_come_with_the_same_embeddings(backbone: BackboneName) -> None:
    _, tactile = models.build_encoders(EncoderConfig(backbone=backbone, embed_dim=8, input_size=32))
    tactile.eval()
    first, second = torch.rand(4, 3, 32, 32), torch.rand(4, 3, 21, 21)
    embedded, features = tactile(first, second, pooled=True)
    assert features.shape == (8, tactile.feature_width)
    assert torch.allclose(embedded, tactile(first, second), atol=1e-5)
    # the embedding is the final layer of exactly these features
    fc = tactile.backbone.fc
    assert isinstance(fc, torch.nn.Linear)
    assert torch.allclose(embedded, torch.nn.functional.normalize(fc(features), dim=-1), atol=1e-5)


@pytest.mark.parametrize("backbone", ["tiny", "resnet10_narrow"])
def test_feature_maps_come_with_the_same_embeddings(backbone: BackboneName) -> None:
    vision, _ = models.build_encoders(EncoderConfig(backbone=backbone, embed_dim=8, input_size=32))
    vision.eval()
    images = torch.rand(4, 1, 32, 32)
    embedded, grid = vision(images, maps=True)
    assert grid.shape == (4, vision.feature_width, 2, 2)  # 32 px at stride 16
    assert torch.allclose(embedded, vision(images), atol=1e-5)
    embedded, features, grid = vision(images, pooled=True, maps=True)
    assert torch.allclose(features, grid.mean(dim=(2, 3)), atol=1e-5)


def test_pooled_features_of_a_backbone_without_them_are_refused() -> None:
    _, tactile = models.build_encoders(EncoderConfig(backbone="tiny", embed_dim=8, input_size=32))
    tactile.backbone = torch.nn.Sequential(torch.nn.Flatten(), torch.nn.LazyLinear(8))
    with pytest.raises(SsvtpError, match="pooled features"):
        tactile(torch.rand(2, 3, 32, 32), pooled=True)


def test_default_is_regnet_y_800mf_with_784_features_to_d() -> None:
    encoder = Encoder(EncoderConfig(), "vision", init_weights=False)
    assert isinstance(encoder.backbone, torchvision.models.RegNet)
    assert (encoder.backbone.fc.in_features, encoder.backbone.fc.out_features) == (784, 8)


@pytest.mark.parametrize("name", ["resnet18", "regnet_y_400mf", "regnet_y_1_6gf"])
def test_other_torchvision_backbones_by_name(name: str) -> None:
    module, features = build_backbone(name)
    assert module.fc.in_features == features  # type: ignore[union-attr]


def test_unknown_backbone_is_a_clear_error() -> None:
    with pytest.raises(SsvtpError, match="unknown backbone 'vgg'"):
        build_backbone("vgg")


def test_pretrained_weights_from_a_local_file(tmp_path: Path) -> None:
    source = torchvision.models.resnet18(weights=None)
    for suffix in ("pth", "safetensors"):
        path = tmp_path / f"resnet18.{suffix}"
        if suffix == "pth":
            torch.save(source.state_dict(), path)  # loaded with weights_only=True
        else:
            save_file(source.state_dict(), str(path))
        encoder = Encoder(EncoderConfig(backbone="resnet18", pretrained=str(path)), "tactile")
        backbone: Any = encoder.backbone
        assert torch.equal(backbone.conv1.weight, source.conv1.weight)
        assert backbone.fc.out_features == 8  # the replaced layer is not loaded


def test_weights_that_do_not_fit_are_refused(tmp_path: Path) -> None:
    path = tmp_path / "wrong.safetensors"
    save_file({"conv1.weight": torch.zeros(1)}, str(path))
    with pytest.raises(WeightsError, match="does not fit"):
        Encoder(EncoderConfig(backbone="resnet18", pretrained=str(path)), "vision")
    with pytest.raises(WeightsError, match="does not exist"):
        Encoder(EncoderConfig(backbone="resnet18", pretrained=str(tmp_path / "nope.pth")), "vision")


def test_from_scratch_notice_is_printed_once(capsys: pytest.CaptureFixture[str]) -> None:
    models._noticed.discard("tiny encoder")
    models.build_encoders(EncoderConfig(backbone="tiny"))
    models.build_encoders(EncoderConfig(backbone="tiny"))
    err = capsys.readouterr().err
    assert err.count("tiny encoder starts from random weights") == 1
