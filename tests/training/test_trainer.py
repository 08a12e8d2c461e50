"""The trainer on synthetic data with the small backbone: it learns, resumes exactly, publishes."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import pytest
import torch
from torch.utils.data import Dataset

from tests.training.conftest import SIZE, tiny_config, tiny_networks
from training.data_contract import BatchContractError, PairSample
from training.distributed import init_distributed
from training.loader import load_checkpoint
from training.metrics import sampled_retrieval
from training.pretrained import WeightsError
from training.registry import Registry
from training.synthetic import SyntheticPairs, SyntheticRotations
from training.trainer import TrainingData, TrainingError, train_and_publish


def test_loss_falls_and_retrieval_beats_chance_by_a_wide_margin(tmp_path: Path) -> None:
    config = tiny_config(optim={"epochs": 6}, rotation={"optim": {"epochs": 2, "lr": 3e-3}})
    data = TrainingData(
        pairs_train=SyntheticPairs(512, SIZE, seed=0),
        pairs_val=SyntheticPairs(128, SIZE, seed=1),  # other textures: held out
        rotation_train=SyntheticRotations(256, 18, SIZE, seed=0),
        rotation_val=SyntheticRotations(64, 18, SIZE, seed=1),
        lineage={"version": "synthetic", "note": "synthetic"},
    )
    manifest = train_and_publish(config, data, tmp_path / "run", tmp_path / "registry")
    assert manifest is not None and manifest.version == "v0001"
    m = manifest.metrics
    assert m["candidates"] == 32  # chance: top-1 1/32 = 3 %, top-5 5/32 = 16 %
    assert m["train_loss_last_epoch"] < 0.75 * m["train_loss_first_epoch"]
    for direction in ("v2t", "t2v"):
        assert m[f"{direction}_top1"] >= 0.30, m
        assert m[f"{direction}_top5"] >= 0.70, m
    assert 0 <= m["rotation_within1"] <= 1
    assert manifest.model.rotation_bins == 18 and "rotation" in manifest.networks

    # the published networks reproduce the validation figures
    loaded = load_checkpoint(tmp_path / "registry", "latest", tmp_path / "cache")
    val = data.pairs_val
    assert val is not None
    items = [val[i] for i in range(len(val))]  # type: ignore[arg-type]
    with torch.no_grad():
        v = loaded.vision(torch.stack([i["vision"] for i in items]))
        t = loaded.tactile(torch.stack([i["tactile"] for i in items]))
    again = sampled_retrieval(v, t, 32, config.validation.draws, config.validation.seed)
    assert again["v2t_top1"] == pytest.approx(m["v2t_top1"], abs=1e-6)
    assert m["modality_gap"] == pytest.approx(float((v.mean(0) - t.mean(0)).norm()), abs=1e-5)

    rows = list(csv.DictReader((tmp_path / "run" / "metrics.csv").open()))
    assert {r["split"] for r in rows} == {"train", "val"}
    assert {r["phase"] for r in rows} == {"contrastive", "rotation"}
    assert json.loads((tmp_path / "run" / "published.json").read_text())["version"] == "v0001"


@pytest.mark.parametrize(
    ("kind", "pairs", "epochs", "at_least"),
    # stacked: seeds 0-2 reach 36-46 % within one bin in 8 epochs of 2048 pairs; turn_scan:
    # 98.4 / 98.8 % (seeds 0, 1) in 3 epochs of 1024. Chance is 3/18 = 17 %.
    [("stacked", 2048, 8, 0.30), ("turn_scan", 1024, 3, 0.80)],
)
def test_the_rotation_phase_learns_relative_rotation_where_the_images_show_it(
    tmp_path: Path, kind: str, pairs: int, epochs: int, at_least: float
) -> None:
    # Oriented gratings on every pair: the network has to find the relative turn from scratch.
    rotation = {"kind": kind, "optim": {"epochs": epochs, "lr": 3e-3}}
    config = tiny_config(optim={"epochs": 0}, rotation=rotation)
    data = TrainingData(
        pairs_train=SyntheticPairs(64, SIZE, seed=0),
        pairs_val=SyntheticPairs(64, SIZE, seed=1),
        rotation_train=SyntheticRotations(pairs, 18, SIZE, seed=0),
        rotation_val=SyntheticRotations(256, 18, SIZE, seed=1),  # other textures
        lineage={"version": "synthetic"},
    )
    manifest = train_and_publish(config, data, tmp_path / "run", tmp_path / "registry")
    assert manifest is not None
    assert manifest.model.rotation_kind == kind
    assert manifest.metrics["rotation_within1"] >= at_least, manifest.metrics


def test_a_rotation_phase_modulo_half_a_turn_learns_and_says_so(tmp_path: Path) -> None:
    # the same gratings as above, labels modulo 180 degrees: scored on the half turn
    rotation = {"period_deg": 180, "optim": {"epochs": 3, "lr": 3e-3}}
    config = tiny_config(optim={"epochs": 0}, rotation=rotation)
    data = TrainingData(
        pairs_train=SyntheticPairs(64, SIZE, seed=0),
        pairs_val=SyntheticPairs(64, SIZE, seed=1),
        rotation_train=SyntheticRotations(1024, 18, SIZE, seed=0),
        rotation_val=SyntheticRotations(256, 18, SIZE, seed=1),
        lineage={"version": "synthetic"},
    )
    manifest = train_and_publish(config, data, tmp_path / "run", tmp_path / "registry")
    assert manifest is not None
    assert manifest.model.rotation_period_deg == 180
    assert manifest.metrics["rotation_within1"] >= 0.8, manifest.metrics


class FailsOnce(Dataset[PairSample]):
    """Raises at the n-th item fetched, like a process dying mid-epoch."""

    def __init__(self, inner: SyntheticPairs, fail_at: int) -> None:
        self.inner, self.fail_at, self.fetched = inner, fail_at, 0

    def __len__(self) -> int:
        return len(self.inner)

    def __getitem__(self, index: int) -> PairSample:
        self.fetched += 1
        if self.fetched == self.fail_at:
            raise RuntimeError("killed")
        return self.inner[index]


def _final_weights(run: Path) -> dict[str, torch.Tensor]:
    from training.checkpoint_io import load_training_state

    state = load_training_state(run / "contrastive")
    assert state is not None
    return {k: v for k, v in state[0].items() if k.startswith("model.")}


@pytest.mark.parametrize("loss", [{}, {"queue_size": 48}], ids=["batch", "queue"])
def test_an_interrupted_run_resumes_to_the_same_weights(
    tmp_path: Path, loss: dict[str, Any]
) -> None:
    """With a queue the momentum copies, their queues and fill resume too, or the weights
    after the resumed steps would differ."""
    config = tiny_config(
        optim={"epochs": 2, "batch_size": 32},
        rotation={"enabled": False},
        run={"state_every_steps": 1},
        loss=loss,
    )
    ctx = init_distributed()

    def data(pairs: Dataset[Any]) -> TrainingData:
        return TrainingData(pairs_train=pairs, pairs_val=SyntheticPairs(32, SIZE, seed=1))

    straight = train_and_publish(
        config, data(SyntheticPairs(128, SIZE)), tmp_path / "a", tmp_path / "reg-a", ctx=ctx
    )
    # 4 steps per epoch: die while fetching the 2nd epoch's second batch
    with pytest.raises(RuntimeError, match="killed"):
        train_and_publish(
            config,
            data(FailsOnce(SyntheticPairs(128, SIZE), 32 * 5 + 3)),
            tmp_path / "b",
            tmp_path / "reg-b",
            ctx=ctx,
        )
    assert not Registry(tmp_path / "reg-b").versions()
    state = json.loads((tmp_path / "b" / "contrastive" / "state.json").read_text())
    assert (state["epoch"], state["step_in_epoch"], state["global_step"]) == (1, 1, 5)
    resumed = train_and_publish(
        config, data(SyntheticPairs(128, SIZE)), tmp_path / "b", tmp_path / "reg-b", ctx=ctx
    )
    assert straight is not None and resumed is not None
    a, b = _final_weights(tmp_path / "a"), _final_weights(tmp_path / "b")
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a), "resumed weights differ from a straight run"
    assert resumed.metrics["v2t_top1"] == straight.metrics["v2t_top1"]


def test_a_run_with_a_queue_learns_and_publishes_only_the_query_encoders(
    tmp_path: Path,
) -> None:
    config = tiny_config(optim={"epochs": 6}, rotation={"enabled": False}, loss={"queue_size": 256})
    data = TrainingData(
        pairs_train=SyntheticPairs(512, SIZE, seed=0),
        pairs_val=SyntheticPairs(128, SIZE, seed=1),
    )
    manifest = train_and_publish(config, data, tmp_path / "run", tmp_path / "registry")
    assert manifest is not None
    m = manifest.metrics
    assert m["train_loss_last_epoch"] < 0.75 * m["train_loss_first_epoch"]
    for direction in ("v2t", "t2v"):  # chance 3 % and 16 %
        assert m[f"{direction}_top1"] >= 0.20, m
        assert m[f"{direction}_top5"] >= 0.50, m
    assert set(manifest.networks) == {"vision", "tactile"}
    state = _final_weights(tmp_path / "run")
    assert int(state["model.momentum.filled"]) == 256  # 8 steps of 64 filled the queue
    copy = state["model.momentum.copies.vision.backbone.fc.weight"]
    assert not torch.equal(copy, state["model.vision.backbone.fc.weight"])  # it lags


def test_a_queue_as_long_as_an_epoch_is_refused_before_training(tmp_path: Path) -> None:
    config = tiny_config(rotation={"enabled": False}, loss={"queue_size": 100})
    data = TrainingData(pairs_train=SyntheticPairs(128, SIZE), pairs_val=None)
    with pytest.raises(TrainingError, match=r"needs more than 164 training pairs .* at most 64"):
        train_and_publish(config, data, tmp_path / "run", tmp_path / "registry")
    assert not (tmp_path / "run").exists() and not Registry(tmp_path / "registry").versions()


def test_a_batch_that_breaks_the_contract_fails_clearly(tmp_path: Path) -> None:
    class ThreeChannelVision(Dataset[dict[str, torch.Tensor]]):
        def __len__(self) -> int:
            return 8

        def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
            return {"vision": torch.rand(3, SIZE, SIZE), "tactile": torch.rand(3, SIZE, SIZE)}

    config = tiny_config(rotation={"enabled": False})
    with pytest.raises(BatchContractError, match=r"batch\['vision'\] must be \(B, 1, S, S\)"):
        train_and_publish(
            config, TrainingData(ThreeChannelVision()), tmp_path / "r", tmp_path / "reg"
        )


def test_a_second_view_of_another_shape_is_refused() -> None:
    from training.data_contract import check_pair_batch

    batch = {
        "vision": torch.rand(4, 1, SIZE, SIZE),
        "tactile": torch.rand(4, 3, SIZE, SIZE),
        "tactile_2": torch.rand(3, 3, SIZE, SIZE),
    }
    with pytest.raises(BatchContractError, match=r"batch\['tactile_2'\] must be \(B, 3, s, s\)"):
        check_pair_batch(batch, SIZE)
    batch["tactile_2"] = torch.rand(4, 3, SIZE // 2, SIZE // 2)  # any square side
    assert check_pair_batch(batch, SIZE)["tactile_2"] is batch["tactile_2"]
    batch["vision_2"] = torch.rand(4, 3, SIZE // 2, SIZE // 2)  # the camera's: one channel
    with pytest.raises(BatchContractError, match=r"batch\['vision_2'\] must be \(B, 1, S, S\)"):
        check_pair_batch(batch, SIZE)
    batch["vision_2"] = torch.rand(4, 1, SIZE // 2, SIZE // 3)
    with pytest.raises(BatchContractError, match=r"batch\['vision_2'\] must be \(B, 1, s, s\)"):
        check_pair_batch(batch, SIZE)
    batch["vision_2"] = torch.rand(4, 1, SIZE // 2, SIZE // 2)
    assert check_pair_batch(batch, SIZE)["vision_2"] is batch["vision_2"]


def test_resuming_with_another_config_is_refused(tmp_path: Path) -> None:
    config = tiny_config(optim={"epochs": 1}, rotation={"enabled": False})
    data = TrainingData(SyntheticPairs(64, SIZE))
    train_and_publish(config, data, tmp_path / "run", tmp_path / "reg")
    other = tiny_config(optim={"epochs": 2}, rotation={"enabled": False})
    with pytest.raises(TrainingError, match="another training configuration"):
        train_and_publish(other, data, tmp_path / "run", tmp_path / "reg")
    # the same config again: everything is done, the same version comes back
    again = train_and_publish(config, data, tmp_path / "run", tmp_path / "reg")
    assert again is not None and again.version == "v0001"
    assert Registry(tmp_path / "reg").versions() == ["v0001"]


def test_a_run_resumes_without_its_progress_bars(tmp_path: Path) -> None:
    """Progress bars are how a run shows itself, not what it computes: a run started at a
    terminal resumes under nohup with --no-progress, in the same run directory."""
    from training.runs import config_digest

    shown = tiny_config(optim={"epochs": 1}, rotation={"enabled": False}, run={"progress": True})
    quiet = tiny_config(optim={"epochs": 1}, rotation={"enabled": False})  # progress off
    assert config_digest(shown) == config_digest(quiet)
    other = tiny_config(optim={"epochs": 1}, rotation={"enabled": False}, run={"seed": 1})
    assert config_digest(other) != config_digest(shown)
    data = TrainingData(SyntheticPairs(64, SIZE))
    first = train_and_publish(shown, data, tmp_path / "run", tmp_path / "reg")
    again = train_and_publish(quiet, data, tmp_path / "run", tmp_path / "reg")
    assert first is not None and again is not None and again.version == first.version


def test_networks_a_parent_starts_never_load_the_configured_weights(tmp_path: Path) -> None:
    """A run seeded by a parent (``ssvtp train --from``) does not read ``pretrained``: the parent's
    weights replace them, so a missing file (or an ImageNet download) must not stop it."""
    missing = str(tmp_path / "never-read.safetensors")
    config = tiny_config(
        encoder={"pretrained": missing},
        optim={"epochs": 1},
        rotation={"pretrained": missing, "optim": {"epochs": 1, "batch_size": 32}},
    )
    data = TrainingData(
        SyntheticPairs(64, SIZE),
        rotation_train=SyntheticRotations(64, config.rotation.bins, SIZE),
    )
    with pytest.raises(WeightsError, match="does not exist"):
        train_and_publish(config, data, tmp_path / "scratch", tmp_path / "reg")
    published = train_and_publish(
        config,
        data,
        tmp_path / "seeded",
        tmp_path / "reg",
        initial=tiny_networks(),
        parent_version="v0007",
    )
    assert published is not None
    assert {n: r.source for n, r in published.initialisation.items()} == dict.fromkeys(
        ("vision", "tactile", "rotation"), "parent"
    )


def test_a_rotation_network_with_no_epochs_comes_only_from_a_parent(tmp_path: Path) -> None:
    """``[training.rotation.optim] epochs = 0`` trains no rotation network: from scratch none is
    published (its random start would read as a trained network in Table III), and its
    configured weights are never read; from a parent, the parent's network is kept as it was."""
    missing = str(tmp_path / "never-read.safetensors")
    config = tiny_config(
        optim={"epochs": 1},
        rotation={"pretrained": missing, "optim": {"lr": 3e-3, "epochs": 0, "batch_size": 32}},
    )
    data = TrainingData(
        SyntheticPairs(64, SIZE),
        rotation_train=SyntheticRotations(64, config.rotation.bins, SIZE),
    )
    scratch = train_and_publish(config, data, tmp_path / "scratch", tmp_path / "reg")
    assert scratch is not None and set(scratch.networks) == {"vision", "tactile"}
    assert scratch.model.rotation_backbone is None
    assert load_checkpoint(tmp_path / "reg", scratch.version, tmp_path / "cache").rotation is None

    parent = tiny_networks()
    seeded = train_and_publish(
        config, data, tmp_path / "seeded", tmp_path / "reg", initial=parent, parent_version="v0001"
    )
    assert seeded is not None and "rotation" in seeded.networks
    rotation = load_checkpoint(tmp_path / "reg", seeded.version, tmp_path / "cache").rotation
    assert rotation is not None
    for name, tensor in rotation.state_dict().items():
        assert torch.equal(tensor, parent["rotation"][name]), name


def test_the_tactile_input_chooses_contact_images_or_raw_frames() -> None:
    """`tactile_input = "frame"` (expressible in TOML, unlike a null gain) gives the raw frames,
    in training and in the checkpoint's spec that task runners prepare frames from."""
    from schemas.config import validate_config
    from schemas.training import TrainingConfig
    from training.data import augment_config, view_config
    from training.trainer import model_spec

    contact = validate_config(TrainingConfig, {"encoder": {"backbone": "tiny"}})
    frame = validate_config(
        TrainingConfig, {"encoder": {"backbone": "tiny", "tactile_input": "frame"}}
    )
    assert augment_config(contact, train=True).contact_gain == 2.0
    assert view_config(model_spec(contact, with_rotation=False)).contact_gain == 2.0
    assert augment_config(frame, train=True).contact_gain is None
    assert view_config(model_spec(frame, with_rotation=False)).contact_gain is None


def test_the_vision_offset_reaches_training_views_only() -> None:
    from schemas.config import validate_config
    from schemas.training import TrainingConfig
    from training.data import augment_config

    config = validate_config(TrainingConfig, {"augment": {"vision_offset_mm": 4}})
    assert augment_config(config, train=True).vision_offset_mm == 4.0
    assert augment_config(config, train=False).vision_offset_mm is None
    plain = validate_config(TrainingConfig, {})
    assert augment_config(plain, train=True).vision_offset_mm is None


def test_the_blur_reaches_training_views_only() -> None:
    from schemas.config import validate_config
    from schemas.training import TrainingConfig
    from training.data import augment_config

    config = validate_config(
        TrainingConfig, {"augment": {"blur_share": 0.5, "blur_sigma_mm": [0.5, 1.5]}}
    )
    train = augment_config(config, train=True)
    assert (train.blur_share, train.blur_sigma_mm) == (0.5, (0.5, 1.5))
    assert augment_config(config, train=False).blur_share == 0.0


@pytest.mark.parametrize(
    ("loss", "option"),
    [
        ({"dense_weight": 1.0}, "dense_weight"),
        ({"paste_share": 0.5, "paste_margin": 0.2}, "paste_margin"),
        ({"paste_share": 0.5, "paste_tactile_weight": 1.0}, "paste_tactile_weight"),
    ],
)
def test_terms_of_one_ranks_batch_are_refused_under_torchrun_and_run_alone(
    loss: dict[str, float], option: str
) -> None:
    from schemas.training import TrainingConfig
    from training.distributed import DistContext
    from training.trainer import check_single_process_terms

    local = TrainingConfig.model_validate({"loss": loss})
    alone = DistContext(rank=0, world=1, local_rank=0, device=torch.device("cpu"))
    ranks = DistContext(rank=0, world=2, local_rank=0, device=torch.device("cpu"))
    check_single_process_terms(local, alone)
    check_single_process_terms(TrainingConfig(), ranks)
    paste_alone = TrainingConfig.model_validate({"loss": {"paste_share": 0.5}})
    check_single_process_terms(paste_alone, ranks)  # pasting without a margin gathers fine
    with pytest.raises(TrainingError, match=f"{option} trains on one process only"):
        check_single_process_terms(local, ranks)
