"""``ssvtp train`` on real shards made by the sim collector: once, ``--watch``, the regression
rule, and one-line errors. The small backbone at 32 x 32, one or two epochs."""

from __future__ import annotations

import hashlib
import json
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import torch
from safetensors.torch import save_file

from schemas.config import Settings, load_config
from schemas.shards import SHARD_DIR
from ssvtp.cli import main
from tests.sim_data import collect_sim_shards
from tests.training.conftest import REPO, publish_tiny, subprocess_env, tiny_toml_text
from training.gate import decide, score
from training.loader import load_checkpoint_dir
from training.models import TinyNet
from training.registry import Registry
from training.runs import RunResult
from training.watch import ShardScanner, WatchOptions, new_samples, watch

PAIRS = 48  # three rounds of 16: two train, one held out
PER_SHARD = 8

TINY_TOML = tiny_toml_text()


def collect(data_dir: Path, pairs: int) -> None:
    """Run the collector up to ``pairs`` acknowledged pairs (it resumes from what is there)."""
    collect_sim_shards(data_dir, pairs, PER_SHARD)


@pytest.fixture(scope="session")
def collected(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Read-only: tests work on copies (``data``)."""
    data_dir = tmp_path_factory.mktemp("train-collected") / "data"
    collect(data_dir, PAIRS)
    return data_dir


@pytest.fixture
def data(collected: Path, tmp_path: Path) -> Path:
    target = tmp_path / "data"
    shutil.copytree(collected, target)
    return target


@pytest.fixture
def tiny_toml(tmp_path: Path) -> Path:
    path = tmp_path / "tiny.toml"
    path.write_text(TINY_TOML)
    return path


def finished_shards(data_dir: Path) -> dict[str, str]:
    return {
        f"{SHARD_DIR}/{p.name}": hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted((data_dir / SHARD_DIR).glob("*.mcap"))
    }


def add_inprogress_shard(data_dir: Path) -> Path:
    """A shard being written: the first half of a real one, under the collector's name."""
    source = sorted((data_dir / SHARD_DIR).glob("*.mcap"))[0]
    target = data_dir / SHARD_DIR / "r0009_p000.mcap.inprogress"
    target.write_bytes(source.read_bytes()[: source.stat().st_size // 2])
    return target


def test_train_once_publishes_the_finished_shards_with_their_sha256_and_metrics(
    data: Path, tiny_toml: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    partial = add_inprogress_shard(data)
    expected = finished_shards(data)
    registry = tmp_path / "registry"
    argv = ["train", "--data", str(data), "--registry", str(registry), "--config", str(tiny_toml)]
    assert main([*argv, "--json"]) == 0
    manifest = json.loads(capsys.readouterr().out)
    assert manifest["version"] == "v0001" and manifest["parent_version"] is None
    lineage = manifest["dataset"]
    assert {s["path"]: s["sha256"] for s in lineage["shards"]} == expected
    assert not any(partial.name in s["path"] for s in lineage["shards"])
    assert lineage["samples"] == PAIRS
    dataset = json.loads((data / "datasets" / lineage["version"] / "manifest.json").read_text())
    assert dataset["splits"]["test"] and dataset["splits"]["train"]  # held out by round
    metrics = manifest["metrics"]
    for key in ("v2t_top1", "t2v_top1", "v2t_top5", "t2v_top5", "rotation_within1"):
        assert 0.0 <= metrics[key] <= 1.0
    assert metrics["retrieval_top1_mean"] == pytest.approx(score(metrics))
    assert manifest["model"]["backbone"] == "tiny"
    random = {"source": "random", "name": None, "file": None, "sha256": None}
    assert manifest["initialisation"] == {"vision": random, "tactile": random, "rotation": random}
    assert Registry(registry).latest() == "v0001"

    # the same data again: the run is found done and nothing new is published
    assert main(argv) == 0
    assert "published v0001" in capsys.readouterr().out
    assert Registry(registry).versions() == ["v0001"]


def test_the_manifest_records_a_weights_file_it_started_from(
    data: Path, tiny_toml: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    weights = tmp_path / "tiny-start.safetensors"
    save_file(TinyNet().state_dict(), str(weights))
    registry = tmp_path / "registry"
    argv = ["train", "--data", str(data), "--registry", str(registry), "--config", str(tiny_toml)]
    assert main([*argv, "--pretrained", str(weights), "--json"]) == 0
    manifest = json.loads(capsys.readouterr().out)
    digest = hashlib.sha256(weights.read_bytes()).hexdigest()
    started = {"source": "file", "name": None, "file": str(weights), "sha256": digest}
    assert manifest["initialisation"] == {n: started for n in ("vision", "tactile", "rotation")}
    assert manifest["training_config"]["encoder"]["pretrained"] == str(weights)


PARENT_V0001 = {"source": "parent", "name": "v0001", "file": None, "sha256": None}


def publish_parent_then_child(
    data: Path,
    registry: Path,
    first: Path,
    second: Path,
    from_version: str,
    capsys: pytest.CaptureFixture[str],
) -> tuple[dict[str, Any], str]:
    """v0001 trained by ``first``, then v0002 by ``second`` ``--from`` it: the child's manifest
    (its --json output) and what the command said on stderr."""
    argv = ["train", "--data", str(data), "--registry", str(registry), "--no-progress"]
    assert main([*argv, "--config", str(first)]) == 0
    assert main([*argv, "--config", str(second), "--from", from_version, "--json"]) == 0
    captured = capsys.readouterr()
    manifest: dict[str, Any] = json.loads(
        captured.out.split("published v0001", 1)[1].split("\n", 1)[1]
    )
    assert manifest["version"] == "v0002" and manifest["parent_version"] == "v0001"
    return manifest, captured.err


def test_from_a_version_starts_its_encoders_there_and_publishes_its_child(
    data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The two-stage schedule: a first stage without a rotation network (and with the tactile
    self term), then a second stage from it with another configuration. A learning rate of
    1e-9 keeps the second stage's encoders at their start, so they must equal the parent's."""
    first, second = tmp_path / "first.toml", tmp_path / "second.toml"
    first.write_text(
        TINY_TOML.replace("[training.rotation]", "[training.rotation]\nenabled = false")
        + "[training.loss]\ntactile_self_weight = 1.0\n"
    )
    second.write_text(TINY_TOML.replace("lr = 0.003\nepochs = 2", "lr = 1e-9\nepochs = 1", 1))
    registry = tmp_path / "registry"
    manifest, said = publish_parent_then_child(data, registry, first, second, "latest", capsys)
    assert "continued as asked" in said and "parent" in said
    assert manifest["initialisation"]["vision"] == PARENT_V0001
    assert manifest["initialisation"]["tactile"] == PARENT_V0001
    assert manifest["initialisation"]["rotation"]["source"] == "random"  # the parent had none
    assert 0.0 <= manifest["metrics"]["parent_retrieval_top1_mean"] <= 1.0
    parent, child = (load_checkpoint_dir(registry / v) for v in ("v0001", "v0002"))
    assert parent.rotation is None and child.rotation is not None
    for name in ("vision", "tactile"):  # weights, not batch-norm statistics (they move)
        have = dict(getattr(child, name).named_parameters())
        for key, tensor in getattr(parent, name).named_parameters():
            assert torch.allclose(have[key], tensor, atol=1e-5), (name, key)


def test_from_a_version_with_no_contrastive_epochs_trains_its_rotation_network_alone(
    data: Path, tiny_toml: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``epochs = 0`` in [training.optim] with --from: the parent's encoders are published as
    they are (every tensor, batch-norm statistics too), and only the rotation network, started
    from the parent's, trains further: more rotation epochs without retraining the encoders."""
    second = tmp_path / "rotation-only.toml"
    second.write_text(TINY_TOML.replace("lr = 0.003\nepochs = 2", "lr = 0.003\nepochs = 0", 1))
    registry = tmp_path / "registry"
    manifest, _ = publish_parent_then_child(data, registry, tiny_toml, second, "v0001", capsys)
    assert manifest["initialisation"] == {
        n: PARENT_V0001 for n in ("vision", "tactile", "rotation")
    }
    metrics = manifest["metrics"]
    assert metrics["retrieval_top1_mean"] == pytest.approx(metrics["parent_retrieval_top1_mean"])
    assert 0.0 <= metrics["rotation_within1"] <= 1.0
    parent, child = (load_checkpoint_dir(registry / v) for v in ("v0001", "v0002"))
    for name in ("vision", "tactile"):
        have = getattr(child, name).state_dict()
        for key, tensor in getattr(parent, name).state_dict().items():
            assert torch.equal(have[key], tensor), (name, key)
    assert parent.rotation is not None and child.rotation is not None
    moved = [
        key
        for key, tensor in parent.rotation.named_parameters()
        if not torch.equal(dict(child.rotation.named_parameters())[key], tensor)
    ]
    assert moved  # the rotation network did train


def test_the_watch_scanner_ignores_a_shard_being_written(data: Path) -> None:
    add_inprogress_shard(data)
    shards = ShardScanner(data).scan()
    assert {f"{SHARD_DIR}/{s.name}": s.sha256 for s in shards} == finished_shards(data)
    assert new_samples(shards, set()) == PAIRS
    assert new_samples(shards, {s.sha256 for s in shards[:2]}) == PAIRS - 2 * PER_SHARD


def _wait_for(predicate: Callable[[], bool], what: str, proc: subprocess.Popen[str]) -> None:
    deadline = time.monotonic() + 60
    while not predicate():
        if proc.poll() is not None:
            raise AssertionError(f"the watcher ended ({proc.returncode}) before {what}")
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.1)


def test_watch_publishes_after_new_shards_land_and_not_while_nothing_changes(
    data: Path, tiny_toml: Path, tmp_path: Path
) -> None:
    registry = Registry(tmp_path / "registry")
    interval = 0.3
    # tolerance 1: this test is about when the watcher trains; the rule has its own test
    command = [
        sys.executable,
        "-m",
        "ssvtp.cli",
        "train",
        "--data",
        str(data),
        "--registry",
        str(registry.root),
        "--config",
        str(tiny_toml),
        "--watch",
        "--watch-min-new",
        "16",
        "--watch-interval-s",
        str(interval),
        "--watch-tolerance",
        "1",
    ]
    log = (tmp_path / "watch.log").open("w+")
    proc = subprocess.Popen(
        command, cwd=REPO, env=subprocess_env(), stdout=log, stderr=subprocess.STDOUT, text=True
    )
    try:
        _wait_for(lambda: registry.latest() == "v0001", "the first version", proc)
        time.sleep(6 * interval)  # nothing changes: nothing is trained or published
        assert registry.versions() == ["v0001"]

        before = set(finished_shards(data))
        collect(data, PAIRS + 16)  # one more round, written while the watcher polls
        _wait_for(lambda: registry.latest() == "v0002", "the second version", proc)
        second = registry.manifest("v0002")
        assert second.parent_version == "v0001"
        shards = {s.path: s.sha256 for s in second.dataset.shards}
        assert shards == finished_shards(data) and set(shards) > before
        assert second.dataset.samples == PAIRS + 16
        assert "parent_retrieval_top1_mean" in second.metrics

        time.sleep(6 * interval)
        assert registry.versions() == ["v0001", "v0002"]
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 0  # a clean stop between polls
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    log.seek(0)
    text = log.read()
    assert "waiting: 0 new acknowledged samples beyond v0001" in text
    assert "published v0002" in text and "stopped" in text
    assert "Traceback" not in text


def test_watch_declines_a_regressed_candidate_once_and_does_not_retrain_it(
    data: Path, tiny_toml: Path, tmp_path: Path
) -> None:
    config = load_config(Settings, tiny_toml).training
    registry = Registry(tmp_path / "registry")
    # tolerance -1: a candidate would have to beat its parent by 1.0 in top-1, which it cannot
    options = WatchOptions(
        data_dir=data,
        registry=registry.root,
        runs_root=tmp_path / "runs",
        cache=tmp_path / "cache",
        min_new=16,
        interval_s=0.2,
        tolerance=-1.0,
    )
    lines: list[str] = []
    results: list[RunResult] = []

    def log(text: str, result: RunResult | None) -> None:
        lines.append(text)
        if result is not None:
            results.append(result)

    stop = threading.Event()
    thread = threading.Thread(target=watch, args=(config, options, stop, log), daemon=True)
    thread.start()
    try:
        deadline = time.monotonic() + 60
        while len(results) < 1 and time.monotonic() < deadline and thread.is_alive():
            time.sleep(0.05)
        assert registry.versions() == ["v0001"]  # the first version has no parent to regress from
        collect(data, PAIRS + 16)
        while len(results) < 2 and time.monotonic() < deadline and thread.is_alive():
            time.sleep(0.05)
        assert len(results) == 2, lines
        declined = results[1]
        assert declined.published is None and not declined.decision.publish
        assert "regressed" in declined.decision.reason and declined.decision.parent is not None
        time.sleep(1.5)  # several polls: the same data is not trained again
        assert sum("training from" in line for line in lines) == 2, lines
        assert registry.versions() == ["v0001"]
    finally:
        stop.set()
        thread.join(30)
    assert not thread.is_alive()
    assert any(line.startswith("not published: regressed") for line in lines)


def test_the_regression_rule_compares_mean_top1_of_both_directions() -> None:
    parent = {"v2t_top1": 0.40, "t2v_top1": 0.30}  # score 0.35
    first = decide(None, parent, 0.02)
    assert first.publish and first.parent is None
    assert decide(parent, {"v2t_top1": 0.40, "t2v_top1": 0.30}, 0.0).publish  # equal: publish
    assert decide(parent, {"v2t_top1": 0.30, "t2v_top1": 0.40}, 0.0).publish  # same mean
    assert decide(parent, {"v2t_top1": 0.36, "t2v_top1": 0.30}, 0.02).publish  # 0.33 within
    worse = decide(parent, {"v2t_top1": 0.34, "t2v_top1": 0.30}, 0.02)  # 0.32 < 0.33
    assert not worse.publish and "regressed" in worse.reason
    assert worse.parent == pytest.approx(0.35) and worse.candidate == pytest.approx(0.32)
    # one direction much better does not hide the other collapsing
    assert not decide(parent, {"v2t_top1": 0.60, "t2v_top1": 0.0}, 0.02).publish
    with pytest.raises(KeyError):
        decide(parent, {"v2t_top1": 0.5}, 0.02)


@pytest.mark.parametrize(
    ("case", "needle"),
    [
        ("backbone", "unknown backbone"),
        ("missing", "does not exist"),
        ("empty", "no finished shards"),
        ("registry-file", "is a file"),
        ("registry-scheme", "http(s) URL"),
        ("min-new", "--watch-min-new"),
        ("from-missing", "v0007"),
        ("from-watch", "drop --from"),
        ("from-shape", "input_size"),
        ("from-rotation", "rotation_bins"),
    ],
)
def test_user_mistakes_are_one_line(
    case: str, needle: str, tmp_path: Path, tiny_toml: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data, registry = tmp_path / "data", str(tmp_path / "registry")
    (data / SHARD_DIR).mkdir(parents=True)
    extra: list[str] = []
    if case == "backbone":
        extra = ["--backbone", "resnet9000"]
    elif case == "missing":
        data = tmp_path / "nowhere"
    elif case == "registry-file":
        (tmp_path / "registry").write_text("not a registry")
    elif case == "registry-scheme":
        registry = "ftp://example.org/registry"
    elif case == "min-new":
        extra = ["--watch", "--watch-min-new", "0"]
    elif case == "from-watch":
        extra = ["--watch", "--from", "latest"]
    elif case.startswith("from-"):
        publish_tiny(tmp_path / "registry")  # v0001: the small backbone at 32 px
        extra = ["--from", "v0007" if case == "from-missing" else "v0001"]
        tiny_toml = tmp_path / "other-shapes.toml"
        if case == "from-rotation":
            tiny_toml.write_text(
                TINY_TOML.replace("[training.rotation]", "[training.rotation]\nbins = 12")
            )
        else:
            tiny_toml.write_text(TINY_TOML.replace("input_size = 32", "input_size = 48"))
    argv = ["train", "--data", str(data), "--registry", registry, "--config", str(tiny_toml)]
    assert main([*argv, *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("ssvtp: error:") and needle in err, err
    assert len(err.splitlines()) == 1 and "Traceback" not in err


def test_neighbour_batches_read_each_training_pair_s_tactile_position(collected: Path) -> None:
    from schemas.config import validate_config
    from schemas.training import TrainingConfig
    from training.data import build_training_data, dataset_version

    manifest = dataset_version(collected)
    optim = {"same_round_share": 0.5, "same_round_neighbours": 4}
    config = validate_config(TrainingConfig, {"encoder": {"backbone": "tiny"}, "optim": optim})
    built = build_training_data(config, collected, manifest)
    train = built.data.pairs_train
    positions = getattr(train, "positions", None)
    assert positions is not None and len(positions) == built.train_samples
    for k in (0, len(positions) - 1):
        index = train.inner.indices[k]  # type: ignore[attr-defined]
        record = built.reader.record(index)
        assert positions[k] == (record.tactile_pose.x, record.tactile_pose.y)
    assert getattr(built.data.pairs_val, "positions", None) is None  # validation draws no batches
    plain = validate_config(TrainingConfig, {"encoder": {"backbone": "tiny"}})
    unclustered = build_training_data(plain, collected, manifest).data.pairs_train
    assert getattr(unclustered, "positions", None) is None


@dataclass
class SelfTermStep:
    """One contrastive step's loss on six collected training pairs, with the batch's second
    views and without them, for the tiny encoders at 32 px and the given ``[training.loss]``."""

    batch: dict[str, Any]
    held: Any  # the validation pairs
    phase: Any  # training.trainer.ContrastivePhase
    with_term: Any  # torch.Tensor
    without: Any


def self_term_step(collected: Path, loss: dict[str, float]) -> SelfTermStep:
    from torch.utils.data import default_collate

    from schemas.config import validate_config
    from schemas.training import TrainingConfig
    from training.data import build_training_data, dataset_version
    from training.distributed import init_distributed
    from training.trainer import ContrastivePhase

    manifest = dataset_version(collected)
    settings = {"encoder": {"backbone": "tiny", "input_size": 32}, "loss": loss}
    config = validate_config(TrainingConfig, settings)
    built = build_training_data(config, collected, manifest)
    batch = default_collate([built.data.pairs_train[k] for k in range(6)])
    phase = ContrastivePhase(config)
    ctx = init_distributed()
    with_term = phase.loss(batch, phase.networks, ctx)
    without = phase.loss({k: batch[k] for k in ("vision", "tactile")}, phase.networks, ctx)
    return SelfTermStep(batch, built.data.pairs_val, phase, with_term, without)


def test_the_tactile_self_term_trains_the_tactile_encoder_on_second_views(collected: Path) -> None:
    import torch

    step = self_term_step(collected, {"tactile_self_weight": 1})
    assert step.batch["tactile"].shape == (6, 3, 32, 32)
    assert step.batch["tactile_2"].shape == (6, 3, 21, 21)  # two thirds of the side
    held = step.held
    assert held is not None and "tactile_2" not in held[0]  # validation scores the pairs alone
    assert step.with_term.item() > step.without.item() > 0  # the term is there, and is a loss
    tactile = list(step.phase.networks["tactile"].parameters())
    grads = torch.autograd.grad(step.with_term, tactile)
    assert all(bool(torch.isfinite(g).all()) and float(g.abs().max()) > 0 for g in grads[:3])


def test_the_vision_self_term_trains_the_camera_trunk_through_its_own_head(
    collected: Path,
) -> None:
    import torch

    step = self_term_step(collected, {"vision_self_weight": 1, "vision_self_head": 16})
    assert step.batch["vision_2"].shape == (6, 1, 21, 21) and "tactile_2" not in step.batch
    held = step.held
    assert held is not None and "vision_2" not in held[0]
    assert step.phase.extras["loss"].self_head is None  # no tactile term asked for
    assert step.with_term.item() > step.without.item() > 0
    vision = step.phase.networks["vision"]
    trunk = [p for n, p in vision.named_parameters() if not n.startswith("backbone.fc.")]
    grads = torch.autograd.grad(step.with_term, trunk[:1])
    plain = torch.autograd.grad(step.without, trunk[:1])
    assert not torch.allclose(grads[0], plain[0])  # the camera's first convolution is asked more


def test_the_dense_term_trains_both_trunks_from_each_pairs_geometry(collected: Path) -> None:
    import torch
    from torch.utils.data import default_collate

    from schemas.config import validate_config
    from schemas.training import TrainingConfig
    from training.data import build_training_data, dataset_version
    from training.data_contract import BatchContractError
    from training.distributed import init_distributed
    from training.trainer import ContrastivePhase

    settings = {
        "encoder": {"backbone": "tiny", "input_size": 32},
        "loss": {"dense_weight": 1.0, "dense_cells": 2},
    }
    config = validate_config(TrainingConfig, settings)
    built = build_training_data(config, collected, dataset_version(collected))
    batch = default_collate([built.data.pairs_train[k] for k in range(6)])
    assert batch["correspondence"].shape == (6, 2, 2, 3)
    held = built.data.pairs_val
    assert held is not None and "correspondence" not in held[0]  # validation: the pairs alone
    phase, ctx = ContrastivePhase(config), init_distributed()
    heads = phase.extras["loss"].dense_heads
    assert isinstance(heads, torch.nn.ModuleDict) and "dense" not in str(phase.networks)
    loss = phase.loss(batch, phase.networks, ctx)
    first_convolutions = [next(phase.networks[m].parameters()) for m in ("vision", "tactile")]
    grads = torch.autograd.grad(loss, [next(heads.parameters()), *first_convolutions])
    assert all(float(g.abs().max()) > 0 for g in grads)
    with pytest.raises(BatchContractError, match="correspondence"):
        phase.loss({k: batch[k] for k in ("vision", "tactile")}, phase.networks, ctx)


def test_pasted_pairs_join_each_batch_as_pairs_of_their_own(collected: Path) -> None:
    import torch
    from torch.utils.data import default_collate

    from schemas.config import validate_config
    from schemas.training import TrainingConfig
    from training.data import build_training_data, dataset_version
    from training.data_contract import BatchContractError
    from training.distributed import init_distributed
    from training.trainer import ContrastivePhase

    settings = {"encoder": {"backbone": "tiny", "input_size": 32}, "loss": {"paste_share": 0.5}}
    config = validate_config(TrainingConfig, settings)
    built = build_training_data(config, collected, dataset_version(collected))
    batch = default_collate([built.data.pairs_train[k] for k in range(6)])
    assert batch["correspondence"].shape == (6, 2, 2, 3)  # the dataset gives the geometry
    phase, ctx = ContrastivePhase(config), init_distributed()
    torch.manual_seed(0)
    pasted, rows = phase._with_pasted(batch, ctx)
    assert pasted["vision"].shape[0] == pasted["tactile"].shape[0] == 9
    assert rows[:, 0].tolist() == [6, 7, 8]
    assert torch.equal(pasted["tactile"][:6], batch["tactile"])
    # each new pair is a real collected one changed within its disc only
    for k in range(6, 9):
        same = [
            float((pasted["tactile"][k] == batch["tactile"][i]).float().mean()) for i in range(6)
        ]
        assert 0.6 < max(same) < 1.0
        assert int(rows[k - 6, 1]) == same.index(max(same))  # and names that pair
    # the loss is the batch's with its pasted pairs: the same draws give the same loss
    torch.manual_seed(1)
    loss = phase.loss(batch, phase.networks, ctx)
    torch.manual_seed(1)
    again, _ = phase._with_pasted(batch, ctx)
    embedded = [phase.networks[m](again[m]) for m in ("vision", "tactile")]
    assert loss.item() == pytest.approx(phase.extras["loss"](*embedded).item(), rel=1e-5)
    own = [phase.networks[m](batch[m]) for m in ("vision", "tactile")]
    assert loss.item() != pytest.approx(phase.extras["loss"](*own).item(), rel=1e-3)
    grads = torch.autograd.grad(
        loss, [next(phase.networks[m].parameters()) for m in ("vision", "tactile")]
    )
    assert all(float(g.abs().max()) > 0 for g in grads)
    with pytest.raises(BatchContractError, match="paste_share"):
        phase.loss({k: batch[k] for k in ("vision", "tactile")}, phase.networks, ctx)


def seeded_phase(loss: dict[str, float]) -> Any:
    """A ContrastivePhase of the tiny encoders at 32 px with the given ``[training.loss]``, from
    the same initial weights at every call, so two phases differ by their loss alone."""
    import torch

    from schemas.config import validate_config
    from schemas.training import TrainingConfig
    from training.trainer import ContrastivePhase

    settings = {"encoder": {"backbone": "tiny", "input_size": 32}, "loss": loss}
    torch.manual_seed(3)
    return ContrastivePhase(validate_config(TrainingConfig, settings))


def six_pair_batch(phase: Any, collected: Path) -> dict[str, Any]:
    """The first six collected training pairs as ``phase``'s config reads them, one batch."""
    from torch.utils.data import default_collate

    from training.data import build_training_data, dataset_version

    built = build_training_data(phase.config, collected, dataset_version(collected))
    batch: dict[str, Any] = default_collate([built.data.pairs_train[k] for k in range(6)])
    return batch


@pytest.mark.parametrize("term", [{"paste_margin": 0.3}, {"paste_tactile_weight": 1.0}])
def test_the_trainer_puts_the_pasted_terms_on_each_pasted_pair_and_its_recipient(
    collected: Path, term: dict[str, float]
) -> None:
    """The margin across the modalities and the hinge within the touch: the trainer's loss is
    the module's on the batch with its pasted pairs and their rows, and above the plain one
    (a pasted view starts out next to its recipient's)."""
    import torch

    from training.distributed import init_distributed

    margin = seeded_phase({"paste_share": 0.5, **term})
    plain = seeded_phase({"paste_share": 0.5, "paste_margin": 0.0})
    batch = six_pair_batch(margin, collected)
    ctx = init_distributed()
    torch.manual_seed(1)
    loss = margin.loss(batch, margin.networks, ctx)
    torch.manual_seed(1)
    again, rows = margin._with_pasted(batch, ctx)
    embedded = [margin.networks[m](again[m]) for m in ("vision", "tactile")]
    by_hand = margin.extras["loss"](*embedded, pasted=rows)
    assert loss.item() == pytest.approx(by_hand.item(), rel=1e-5)
    torch.manual_seed(1)
    assert loss.item() > plain.loss(batch, plain.networks, ctx).item()


def test_the_trainer_adds_the_gap_between_its_batch_s_two_clouds(collected: Path) -> None:
    import torch

    from training.distributed import init_distributed
    from training.losses import squared_modality_gap

    gapped, plain = seeded_phase({"gap_weight": 4.0}), seeded_phase({"gap_weight": 0.0})
    batch = six_pair_batch(gapped, collected)
    ctx = init_distributed()
    with torch.no_grad():
        vision, tactile = (gapped.networks[m](batch[m]) for m in ("vision", "tactile"))
        gap = squared_modality_gap(vision, tactile).item()
        difference = (
            gapped.loss(batch, gapped.networks, ctx) - plain.loss(batch, plain.networks, ctx)
        ).item()
    assert gap > 1e-3  # untrained encoders: two clouds apart
    assert difference == pytest.approx(4.0 * gap, rel=1e-4)


def test_the_trainer_adds_the_spread_of_its_batch_s_local_gaps(collected: Path) -> None:
    import torch

    from training.distributed import init_distributed
    from training.losses import local_gap_spread

    settings = {"local_gap_weight": 3.0, "local_gap_neighbours": 2}
    local, plain = seeded_phase(settings), seeded_phase({"local_gap_weight": 0.0})
    batch = six_pair_batch(local, collected)
    ctx = init_distributed()
    with torch.no_grad():
        vision, tactile = (local.networks[m](batch[m]) for m in ("vision", "tactile"))
        spread = local_gap_spread(vision, tactile, 2).item()
        difference = (
            local.loss(batch, local.networks, ctx) - plain.loss(batch, plain.networks, ctx)
        ).item()
    assert spread > 1e-4  # untrained encoders: pairs offset each their own way
    assert difference == pytest.approx(3.0 * spread, rel=1e-4)


def test_the_trainer_pastes_what_the_config_names(collected: Path) -> None:
    import torch
    from torch.utils.data import default_collate

    from dataset.paste import with_pasted
    from schemas.config import validate_config
    from schemas.training import TrainingConfig
    from training.data import build_training_data, dataset_version
    from training.distributed import init_distributed
    from training.trainer import ContrastivePhase

    loss = {
        "paste_share": 0.5,
        "paste_from": "salient",
        "paste_content": "relief",
        "paste_donors": "strongest",
    }
    settings = {"encoder": {"backbone": "tiny", "input_size": 32}, "loss": loss}
    config = validate_config(TrainingConfig, settings)
    built = build_training_data(config, collected, dataset_version(collected))
    batch = default_collate([built.data.pairs_train[k] for k in range(6)])
    phase, ctx = ContrastivePhase(config), init_distributed()
    views = (batch["vision"], batch["tactile"], batch["correspondence"])
    torch.manual_seed(0)
    pasted, _ = phase._with_pasted(batch, ctx)
    torch.manual_seed(0)
    relief = with_pasted(*views, 0.5, 2.0, salient=True, relief_only=True, strongest=True)
    assert torch.equal(pasted["tactile"], relief[1]) and torch.equal(pasted["vision"], relief[0])
    for relief_only, strongest in ((True, False), (False, True)):
        torch.manual_seed(0)
        other = with_pasted(
            *views, 0.5, 2.0, salient=True, relief_only=relief_only, strongest=strongest
        )
        assert not torch.equal(relief[1], other[1])


def test_the_self_term_on_its_own_head_trains_head_and_trunk_not_the_published_layer(
    collected: Path,
) -> None:
    import torch

    from training.models import Encoder

    step = self_term_step(collected, {"tactile_self_weight": 1, "tactile_self_head": 16})
    head = step.phase.extras["loss"].self_head
    assert isinstance(head, torch.nn.Sequential) and "self_head" not in str(step.phase.networks)
    assert step.with_term.item() > step.without.item() > 0
    tactile = step.phase.networks["tactile"]
    # the term's gradient reaches the head and the trunk, never the published final layer
    trunk = [p for n, p in tactile.named_parameters() if not n.startswith("backbone.fc.")]
    assert isinstance(tactile, Encoder) and isinstance(tactile.backbone.fc, torch.nn.Linear)
    fc = list(tactile.backbone.fc.parameters())
    grads = torch.autograd.grad(step.with_term, [*head.parameters(), *trunk, *fc])
    plain = torch.autograd.grad(step.without, [*trunk, *fc])
    n_head, n_trunk = len(list(head.parameters())), len(trunk)
    assert all(float(g.abs().max()) > 0 for g in grads[:n_head])
    assert not torch.allclose(grads[n_head], plain[0])  # the first convolution's
    for g, g_plain in zip(grads[n_head + n_trunk :], plain[n_trunk:], strict=True):
        assert torch.allclose(g, g_plain, atol=1e-6)
