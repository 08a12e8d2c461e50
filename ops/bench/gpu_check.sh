#!/usr/bin/env bash
# The prepared GPU check for the training issue: throughput at batch 512 with the data path
# included (trainer vs plain loop, synthetic data behind a DataLoader) and the batched GPU
# augmentation path of the loader. Run from the repository root on the device machine:
#   bash ops/bench/gpu_check.sh [OUT_DIR]
# Results land in OUT_DIR (default $OUT, else bench-out) as JSON and text. Needs the project
# installed (.venv here, else a python3 with `pip install -e .` and the constraints).
set -euo pipefail
out="${1:-${OUT:-bench-out}}"
mkdir -p "$out"
py=".venv/bin/python"
[ -x "$py" ] || py="python3"
nvidia-smi --query-gpu=name,memory.total --format=csv > "$out/gpu.txt" 2>&1 || true
"$py" ops/bench/bench_train.py --backbones tiny,regnet_y_800mf --batch 512 --steps 6 \
    --repeats 2 --threads 8 --json > "$out/train_batch512.json"
"$py" ops/bench/bench_loader.py --pairs 512 --device cuda --json > "$out/loader_cuda.json"
cat "$out"/*.json
