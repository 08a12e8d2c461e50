"""Loader throughput: augmented contrastive pairs per second on one CPU core, against a baseline
measured in the same run: the same pairs as JPEG files in the public layout, loaded with PIL and
classic torchvision transforms (the way the public release is usually loaded).

    OMP_NUM_THREADS=1 .venv/bin/python ops/bench/bench_loader.py --pairs 200 [--device cuda]

Ours: MCAP shard -> zstd chunk -> RawImage -> area prescale -> one OpenCV warp per image ->
ColorJitter (random order) -> float tensors, i.e. ``ContrastivePairs[i]`` in one process.
Baseline: ``PIL.Image.open`` of both JPEGs -> torchvision.transforms (v1) RandomRotation(360),
CenterCrop, RandomAffine(translate=0.02), RandomHorizontalFlip, ColorJitter with the paper's
values -> ToTensor; tactile padded to square and resized to 128 first.
With ``--device cuda``: the batched torch path on the GPU (batch 512), and what training two
RegNetY-800MF encoders at 128 x 128 consumes per second, for comparison.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import cv2
import torch
from sim_dataset import collect_dataset

from dataset.public_layout import export_public
from dataset.torch_datasets import ContrastivePairs, augment_on_device
from dataset.versions import DatasetStore


def baseline_transforms() -> tuple[object, object]:
    from torchvision import transforms as T  # noqa: N812  (classic v1 API on PIL images)

    vision = T.Compose(
        [
            T.Grayscale(num_output_channels=3),
            T.RandomRotation(360, interpolation=T.InterpolationMode.BILINEAR),
            T.CenterCrop(128),
            T.RandomAffine(0, translate=(0.02, 0.02)),
            T.RandomHorizontalFlip(),
            T.ColorJitter(brightness=(0.8, 1.1), contrast=(0.7, 1.3), saturation=0.2),
            T.ToTensor(),
        ]
    )
    tactile = T.Compose(
        [
            T.Pad((40, 0)),  # 240 x 320 -> 320 x 320, as the original code padded to square
            T.RandomRotation(360, interpolation=T.InterpolationMode.BILINEAR),
            T.Resize(128, antialias=True),
            T.RandomAffine(0, translate=(0.02, 0.02)),
            T.RandomHorizontalFlip(),
            T.ColorJitter(brightness=(0.9, 1.1), contrast=(0.9, 1.1), saturation=0.2, hue=0.05),
            T.ToTensor(),
        ]
    )
    return vision, tactile


def run_baseline(folder: Path, n: int, repeats: int) -> float:
    from PIL import Image

    vision_t, tactile_t = baseline_transforms()
    rows = (folder / "train.csv").read_text().splitlines()[1:]
    pairs = [row.split(",")[:2] for row in rows][:n]
    best = 0.0
    for _ in range(repeats):
        start = time.perf_counter()
        for url, tac in pairs:
            with Image.open(folder / url) as v, Image.open(folder / tac) as t:
                vision_t(v.convert("RGB"))  # type: ignore[operator]
                tactile_t(t.convert("RGB"))  # type: ignore[operator]
        best = max(best, len(pairs) / (time.perf_counter() - start))
    return best


def run_ours(data: ContrastivePairs, n: int, repeats: int) -> float:
    best = 0.0
    for epoch in range(repeats):
        data.set_epoch(epoch)
        start = time.perf_counter()
        for i in range(n):
            data[i]
        best = max(best, n / (time.perf_counter() - start))
    return best


def run_device(data_dir: Path, device: str, batch: int = 512) -> dict[str, float]:
    from torch.utils.data import DataLoader
    from torchvision.models import regnet_y_800mf

    store = DatasetStore(data_dir)
    manifest = store.latest()
    raw = ContrastivePairs(store.reader(manifest), augment="device")
    loader = DataLoader(raw, batch_size=min(batch, len(raw)), num_workers=4, drop_last=False)
    batches = [b for b in loader]
    for b in batches[:1]:
        augment_on_device(b, raw.config, device)
    torch.cuda.synchronize()
    start = time.perf_counter()
    count = 0
    for _ in range(5):
        for b in batches:
            out = augment_on_device(b, raw.config, device)
            count += out["vision"].shape[0]
    torch.cuda.synchronize()
    augment_rate = count / (time.perf_counter() - start)
    nets = [regnet_y_800mf(num_classes=8).to(device) for _ in range(2)]
    params = [p for n in nets for p in n.parameters()]
    opt = torch.optim.Adam(params, lr=6e-5)
    x = torch.rand(batch, 3, 128, 128, device=device)
    for step in range(8):
        if step == 3:
            torch.cuda.synchronize()
            start = time.perf_counter()
        with torch.autocast("cuda", dtype=torch.bfloat16):
            v, t = nets[0](x), nets[1](x)
            logits = (
                torch.nn.functional.normalize(v, dim=1) @ torch.nn.functional.normalize(t, dim=1).T
            )
            loss = torch.nn.functional.cross_entropy(
                logits.float(), torch.arange(batch, device=device)
            )
        opt.zero_grad()
        loss.backward()  # type: ignore[no-untyped-call]
        opt.step()
    torch.cuda.synchronize()
    train_rate = 5 * batch / (time.perf_counter() - start)
    return {"gpu_augment_pairs_per_s": augment_rate, "regnet_train_pairs_per_s": train_rate}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--pairs", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--device", default=None, help="e.g. cuda: also the batched GPU path")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        data_dir = collect_dataset(root, args.pairs, (0.0, 0.25, 0.0, 0.25))
        store = DatasetStore(data_dir)
        manifest = store.latest()
        export_public(store.reader(manifest), manifest, root / "public")
        ours_data = ContrastivePairs(store.reader(manifest), seed=0)
        n = len(ours_data)
        # interleave so both see the same machine load
        baseline = run_baseline(root / "public", n, 1)
        ours = run_ours(ours_data, n, 1)
        for _ in range(args.repeats - 1):
            baseline = max(baseline, run_baseline(root / "public", n, 1))
            ours = max(ours, run_ours(ours_data, n, 1))
        result: dict[str, float | int | str] = {
            "pairs": n,
            "ours_pairs_per_s_per_core": round(ours, 1),
            "baseline_pil_torchvision_pairs_per_s_per_core": round(baseline, 1),
            "ratio": round(ours / baseline, 2),
        }
        if args.device:
            result.update({k: round(v, 1) for k, v in run_device(data_dir, args.device).items()})
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        for key, value in result.items():
            print(f"{key}: {value}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
