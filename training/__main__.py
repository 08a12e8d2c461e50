"""``python -m training``: the trainer core on synthetic data (tests, benchmarks, torchrun).

    python -m training --run-dir RUN --registry REG [--config FILE.toml] [--epochs N] ...
    torchrun --nproc_per_node=2 -m training --run-dir RUN --registry REG ...

The TOML file's ``[training]`` table is a :class:`schemas.training.TrainingConfig`; flags
override it. The real-data command (``ssvtp train``) builds its datasets from the shards and
calls the same :func:`training.trainer.train_and_publish`.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from schemas.config import describe_validation_error, read_toml, validate_config
from schemas.errors import SsvtpError
from schemas.training import TrainingConfig


def load_training_config(path: Path | None, overrides: dict[str, Any]) -> TrainingConfig:
    data: dict[str, Any] = dict(read_toml(path).get("training", {})) if path else {}
    for section, values in overrides.items():
        data[section] = {**data.get(section, {}), **values}
    try:
        return validate_config(TrainingConfig, data)
    except ValidationError as err:
        raise SsvtpError(describe_validation_error(err, "training configuration")) from None


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m training", description=__doc__.split("\n")[0])
    parser.add_argument("--run-dir", type=Path, required=True, help="state, metrics; resumable")
    parser.add_argument("--registry", required=True, help="registry directory or http(s) URL")
    parser.add_argument("--config", type=Path, help="TOML file with a [training] table")
    parser.add_argument("--n-train", type=int, default=512, help="synthetic training pairs")
    parser.add_argument("--n-val", type=int, default=128, help="synthetic held-out pairs")
    parser.add_argument("--size", type=int, help="input side in pixels (encoder.input_size)")
    parser.add_argument("--backbone", help="encoder and rotation backbone")
    parser.add_argument("--epochs", type=int)
    parser.add_argument("--batch", type=int, help="contrastive global batch size")
    parser.add_argument("--lr", type=float)
    parser.add_argument("--state-every", type=int, help="steps between training states")
    parser.add_argument("--no-rotation", action="store_true", help="skip the rotation network")
    parser.add_argument("--delay", type=float, default=0.0, help="seconds per item (tests)")
    parser.add_argument("--no-progress", action="store_true")
    parser.add_argument("--json", action="store_true", help="print the manifest as JSON")
    return parser.parse_args(argv)


def overrides_from(args: argparse.Namespace) -> dict[str, Any]:
    encoder: dict[str, Any] = {}
    optim: dict[str, Any] = {}
    rotation: dict[str, Any] = {}
    run: dict[str, Any] = {}
    if args.size is not None:
        encoder["input_size"] = args.size
    if args.backbone is not None:
        encoder["backbone"] = rotation["backbone"] = args.backbone
    if args.epochs is not None:
        optim["epochs"] = args.epochs
        rotation["optim"] = {"epochs": args.epochs, "batch_size": 32}
    if args.batch is not None:
        optim["batch_size"] = args.batch
    if args.lr is not None:
        optim["lr"] = args.lr
        rotation.setdefault("optim", {"batch_size": 32})["lr"] = args.lr
    if args.no_rotation:
        rotation["enabled"] = False
    if args.state_every is not None:
        run["state_every_steps"] = args.state_every
    if args.no_progress:
        run["progress"] = False
    found = {"encoder": encoder, "optim": optim, "rotation": rotation, "run": run}
    return {k: v for k, v in found.items() if v}


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        from training.synthetic import SyntheticPairs, SyntheticRotations
        from training.trainer import TrainingData, set_threads_for_world, train_and_publish

        set_threads_for_world()
        config = load_training_config(args.config, overrides_from(args))
        size, seed, bins = config.encoder.input_size, config.run.seed, config.rotation.bins
        # held-out data from another seed: a different set of textures, like held-out rounds
        data = TrainingData(
            pairs_train=SyntheticPairs(
                args.n_train,
                size,
                seed,
                delay_s=args.delay,
                second_view=config.loss.tactile_self_weight > 0,
                vision_second_view=config.loss.vision_self_weight > 0,
            ),
            pairs_val=SyntheticPairs(args.n_val, size, seed + 1),
            rotation_train=SyntheticRotations(args.n_train, bins, size, seed, delay_s=args.delay),
            rotation_val=SyntheticRotations(args.n_val, bins, size, seed + 1),
            lineage={
                "version": f"synthetic-{seed}-{args.n_train}",
                "note": "synthetic",
                "samples": args.n_train,
            },
        )
        manifest = train_and_publish(config, data, args.run_dir, args.registry)
    except SsvtpError as err:
        print(f"python -m training: error: {err}", file=sys.stderr)
        return 2
    if manifest is not None:
        if args.json:
            print(manifest.model_dump_json(indent=2))
        else:
            metrics = ", ".join(f"{k} {v:.3f}" for k, v in sorted(manifest.metrics.items()))
            print(f"published {manifest.version} to {args.registry}: {metrics}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
