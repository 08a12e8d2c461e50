"""Contrastive training throughput (pairs/s): our trainer against a plain loop, same run.

A pair = one vision + one tactile image (128 x 128 by default) through both encoders, forward
and backward, and the Adam step; the data path is included: the synthetic generator
(:mod:`training.synthetic`) behind a DataLoader, as a real dataset would be.

Baseline, measured in the same run on the same data, models and batch: the plain single-process
loop (DataLoader with shuffle, forward, symmetric InfoNCE, backward, Adam step) without our
machinery (seeded epoch sampler, batch contract checks, gradient clipping, the scaler, the
per-step loss check and progress bar, CSV metrics). Each variant runs ``--repeats`` times,
alternating; the best of each is reported, and the ratio ours / plain.

Usage: OMP_NUM_THREADS=1 .venv/bin/python ops/bench/bench_train.py [--backbones tiny,regnet_y_800mf]
       [--steps 8] [--batch 32] [--size 128] [--threads 1] [--json]

On a machine with a GPU both loops run on it (the trainer adds mixed precision there, the plain
loop does not); ``ops/bench/gpu_check.sh`` is the prepared device run (batch 512).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import torch  # noqa: E402
from machine import cpu_model  # noqa: E402
from torch.utils.data import DataLoader  # noqa: E402

from schemas.training import TrainingConfig  # noqa: E402
from training.distributed import DistContext, init_distributed  # noqa: E402
from training.losses import info_nce  # noqa: E402
from training.synthetic import SyntheticPairs  # noqa: E402
from training.trainer import ContrastivePhase, MetricsLog, fit  # noqa: E402


def make_config(backbone: str, size: int, batch: int, steps: int) -> TrainingConfig:
    return TrainingConfig.model_validate(
        {
            "encoder": {"backbone": backbone, "input_size": size},
            "optim": {"batch_size": batch, "epochs": 1},
            "run": {"progress": False, "state_every_steps": 10 * steps, "log_every_steps": 10},
        }
    )


def plain(config: TrainingConfig, data: SyntheticPairs, steps: int, device: torch.device) -> float:
    """The loop anyone would write first (on the trainer's device, no mixed precision);
    returns seconds for ``steps`` steps."""
    torch.manual_seed(0)
    phase = ContrastivePhase(config)
    vision = phase.networks["vision"].to(device)
    tactile = phase.networks["tactile"].to(device)
    params = [*vision.parameters(), *tactile.parameters()]
    optimizer = torch.optim.Adam(params, lr=config.optim.lr)
    loader = DataLoader(data, batch_size=config.optim.batch_size, shuffle=True, drop_last=True)
    start = time.perf_counter()
    for step, batch in enumerate(loader):
        v, t = batch["vision"].to(device), batch["tactile"].to(device)
        loss = info_nce(vision(v), tactile(t), torch.e, True)
        optimizer.zero_grad()
        loss.backward()  # type: ignore[no-untyped-call]
        optimizer.step()
        if step + 1 >= steps:
            break
    synchronize(device)
    return time.perf_counter() - start


def synchronize(device: torch.device) -> None:
    """Wait for queued GPU work, so a timer stops after it, not when it was queued."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def ours(config: TrainingConfig, data: SyntheticPairs, steps: int, context: DistContext) -> float:
    torch.manual_seed(0)
    phase = ContrastivePhase(config)
    with tempfile.TemporaryDirectory(prefix="bench-train-") as tmp:
        log = MetricsLog(Path(tmp), enabled=True)
        start = time.perf_counter()
        fit(
            phase,
            data,
            None,
            config.optim,
            config,
            Path(tmp) / "state",
            context,
            log,
            max_steps=steps,
        )
        synchronize(context.device)
        return time.perf_counter() - start


def data_only(data: SyntheticPairs, batch: int, steps: int) -> float:
    loader = DataLoader(data, batch_size=batch, shuffle=True, drop_last=True)
    start = time.perf_counter()
    for step, _ in enumerate(loader):
        if step + 1 >= steps:
            break
    return time.perf_counter() - start


def bench(backbone: str, size: int, batch: int, steps: int, repeats: int) -> dict[str, Any]:
    config = make_config(backbone, size, batch, steps)
    data = SyntheticPairs(batch * steps, size, seed=0)
    pairs = batch * steps
    best = {"plain": float("inf"), "ours": float("inf")}
    context = init_distributed()
    device = context.device  # the trainer's: the GPU when there is one
    for _ in range(repeats):
        best["plain"] = min(best["plain"], plain(config, data, steps, device))
        best["ours"] = min(best["ours"], ours(config, data, steps, context))
    data_s = data_only(data, batch, steps)
    return {
        "device": str(device),
        "backbone": backbone,
        "size": size,
        "batch": batch,
        "steps": steps,
        "plain_pairs_per_s": pairs / best["plain"],
        "ours_pairs_per_s": pairs / best["ours"],
        "ratio_ours_over_plain": best["plain"] / best["ours"],
        "data_only_pairs_per_s": pairs / data_s,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--backbones", default="tiny,regnet_y_800mf")
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--steps", type=int, default=8)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (per core: 1)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    results = [
        bench(name, args.size, args.batch, args.steps, args.repeats)
        for name in args.backbones.split(",")
    ]
    if args.json:
        gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else None
        summary = {"cpu": cpu_model(), "gpu": gpu, "threads": args.threads, "results": results}
        print(json.dumps(summary))
        return 0
    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "none"
    print(
        f"CPU: {cpu_model()}, GPU: {gpu}, torch threads {args.threads}, torch {torch.__version__}"
    )
    columns = ["backbone", "input", "batch", "steps", "plain pairs/s", "ours pairs/s"]
    print("| " + " | ".join([*columns, "ours/plain", "data only"]) + " |")
    print("|---|---|---|---|---|---|---|---|")
    for r in results:
        print(
            f"| {r['backbone']} | {r['size']} | {r['batch']} | {r['steps']} | "
            f"{r['plain_pairs_per_s']:.1f} | {r['ours_pairs_per_s']:.1f} | "
            f"{r['ratio_ours_over_plain']:.2f}x | {r['data_only_pairs_per_s']:.0f} |"
        )
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
