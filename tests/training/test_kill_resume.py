"""A training run SIGKILLed mid-epoch resumes from its last state and finishes; torchrun with two
CPU processes (gloo) trains and publishes exactly one version."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

from safetensors.torch import load_file

from tests.training.conftest import REPO, subprocess_env
from training.registry import Registry

COMMON = ["--backbone", "tiny", "--size", "32", "--n-val", "32", "--no-progress", "--lr", "3e-3"]


def _state(run: Path) -> dict[str, int] | None:
    try:
        return json.loads((run / "contrastive" / "state.json").read_text())  # type: ignore[no-any-return]
    except (FileNotFoundError, json.JSONDecodeError):
        return None


def test_sigkill_mid_epoch_then_resume_finishes(tmp_path: Path) -> None:
    run, registry = tmp_path / "run", tmp_path / "registry"
    args = [
        sys.executable,
        "-m",
        "training",
        "--run-dir",
        str(run),
        "--registry",
        str(registry),
        *COMMON,
        "--epochs",
        "2",
        "--batch",
        "32",
        "--n-train",
        "256",
        "--state-every",
        "1",
        "--no-rotation",
    ]
    # 8 steps per epoch; 20 ms per item makes a step take about 0.6 s, so the kill lands mid-epoch
    child = subprocess.Popen(
        [*args, "--delay", "0.02"],
        cwd=REPO,
        env=subprocess_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    deadline = time.monotonic() + 90
    try:
        while True:
            state = _state(run)
            if state and state["epoch"] == 0 and state["step_in_epoch"] >= 2:
                break
            assert child.poll() is None, child.communicate()
            assert time.monotonic() < deadline, "training never reached the middle of epoch 1"
            time.sleep(0.05)
        child.send_signal(signal.SIGKILL)
        child.wait(10)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    killed_at = _state(run)
    assert killed_at is not None and killed_at["epoch"] == 0 and 0 < killed_at["step_in_epoch"] < 8
    assert not Registry(registry).versions()  # killed before publishing

    done = subprocess.run(
        args, cwd=REPO, env=subprocess_env(), capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    assert f"resuming at epoch 1, step {killed_at['step_in_epoch']}" in done.stderr
    final = _state(run)
    assert final is not None and final["done"] and final["global_step"] == 16  # none lost/redone
    assert Registry(registry).versions() == ["v0001"]


def _torchrun_training(run: Path, registry: Path, *args: str) -> subprocess.CompletedProcess[str]:
    """``python -m training`` on synthetic data under torchrun, two CPU processes."""
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "torch.distributed.run",
            "--standalone",
            "--nproc_per_node=2",
            "-m",
            "training",
            "--run-dir",
            str(run),
            "--registry",
            str(registry),
            *COMMON,
            *args,
        ],
        cwd=REPO,
        env=subprocess_env(),
        capture_output=True,
        text=True,
        timeout=240,
    )


def test_torchrun_two_cpu_processes_publish_one_version(tmp_path: Path) -> None:
    run, registry = tmp_path / "run", tmp_path / "registry"
    result = _torchrun_training(
        run, registry, "--epochs", "2", "--batch", "64", "--n-train", "256", "--json"
    )
    assert result.returncode == 0, result.stderr[-3000:]
    assert Registry(registry).versions() == ["v0001"]
    manifest = Registry(registry).manifest("latest")
    assert {"vision", "tactile", "rotation"} <= set(manifest.networks)
    assert manifest.metrics["v2t_top1"] > 0 and "rotation_within1" in manifest.metrics
    # one published manifest printed, by rank 0 only
    assert result.stdout.count('"version": "v0001"') == 1
    # 256 pairs / global batch 64 = 4 steps per epoch on each rank, 2 epochs
    state = _state(run)
    assert state is not None and state["global_step"] == 8


def test_torchrun_trains_the_self_terms_on_their_own_heads(tmp_path: Path) -> None:
    # the second views go through the one DDP-wrapped forward call with their pooled features,
    # and the heads (the loss's, not published) are trained on every rank alike
    config = tmp_path / "self.toml"
    config.write_text(
        "[training.loss]\ntactile_self_weight = 1.0\ntactile_self_head = 16\n"
        "vision_self_weight = 0.5\nvision_self_head = 8\n"
    )
    run, registry = tmp_path / "run", tmp_path / "registry"
    args = ["--config", str(config), "--epochs", "1", "--batch", "64", "--n-train", "128"]
    result = _torchrun_training(run, registry, *args, "--no-rotation", "--json")
    assert result.returncode == 0, result.stderr[-3000:]
    manifest = Registry(registry).manifest("latest")
    assert set(manifest.networks) == {"vision", "tactile"}  # the head is not published
    assert manifest.training_config["loss"]["tactile_self_head"] == 16
    (state,) = (run / "contrastive").glob("state-*.safetensors")  # the head is trained, resumable
    tensors = load_file(str(state))
    assert len([k for k in tensors if k.startswith("model.loss.self_head.")]) == 4
    assert len([k for k in tensors if k.startswith("model.loss.vision_self_head.")]) == 4
