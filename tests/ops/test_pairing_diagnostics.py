"""``ops/bench/pairing_diagnostics.py``: each mode trains on the pairing it names."""

from __future__ import annotations

import pytest
import torch
from pairing_diagnostics import CameraBoth, TactileBoth, _mode_config

from dataset.augment import AugmentConfig
from dataset.reader import ShardReader
from dataset.torch_datasets import ContrastivePairs
from dataset.versions import DatasetStore, create_version
from schemas.training import TrainingConfig
from tests.sim_data import collect_sim_shards

# the un-augmented views, with the recipe's contact image on the tactile side
VIEWS = AugmentConfig(geometry=False, color=False, contact_gain=2.0)
GREY = torch.tensor([0.299, 0.587, 0.114]).view(3, 1, 1)


@pytest.fixture(scope="module")
def reader(tmp_path_factory: pytest.TempPathFactory) -> ShardReader:
    data = collect_sim_shards(tmp_path_factory.mktemp("pairings") / "data", pairs=20)
    create_version(data, test_rounds=[1])
    store = DatasetStore(data)
    return store.reader(store.latest())


def test_mode_config_trains_the_contrastive_phase_only() -> None:
    config = _mode_config(TrainingConfig(), "cross", epochs=3)
    assert not config.rotation.enabled
    assert config.optim.epochs == config.validation.every_epochs == 3
    assert config.encoder.tactile_input == TrainingConfig().encoder.tactile_input
    assert _mode_config(TrainingConfig(), "cross_raw", 3).encoder.tactile_input == "frame"


def test_camera_mode_gives_both_encoders_the_camera_image(reader: ShardReader) -> None:
    item = CameraBoth(reader, config=VIEWS)[0]
    method = ContrastivePairs(reader, config=VIEWS)[0]
    assert torch.allclose(item["vision"], method["vision"])
    # the camera image, replicated, with no contact image made of it
    assert (item["tactile"] - item["vision"]).abs().max() <= 1.5 / 255
    assert (item["tactile"] - method["tactile"]).abs().mean() > 10 / 255


def test_tactile_mode_gives_the_vision_encoder_the_contact_images_grey(
    reader: ShardReader,
) -> None:
    item = TactileBoth(reader, config=VIEWS)[0]
    method = ContrastivePairs(reader, config=VIEWS)[0]
    # the tactile side is the method's contact image, made once (not of a contact image again)
    assert (item["tactile"] - method["tactile"]).abs().max() <= 1.5 / 255
    grey = (item["tactile"] * GREY).sum(0)
    # on the sensor: the 12 mm wide frame fills the 16 mm square's middle 96 of 128 columns (the
    # padding beside it is each view's own no-image value)
    sensor = slice(18, 110)
    diff = (item["vision"][0] - grey)[:, sensor].abs()
    assert float(diff.max()) <= 2.5 / 255
