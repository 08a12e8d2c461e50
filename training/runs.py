"""One real training run: train into a private staging registry, then publish or decline.

Training goes through :func:`training.trainer.train_and_publish` into ``RUN/staged`` (a registry
of its own), so the candidate exists as a complete, verified version before anyone sees it. Then
the rule of :mod:`training.gate` decides (for a watched run that continues a parent; a
continuation the user asked for, ``ssvtp train --from``, is published either way) and the staged
files are published to the real registry under the run's id, or not at all.

The run directory is a pure function of (dataset version, training configuration but its
progress bars, parent): running the same command again after a kill resumes the same run, and a
run already published publishes nothing new (the registry's run-id idempotence). A declined run
is remembered in ``RUN/decision.json`` and not trained again.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from torch import nn

from schemas.training import CheckpointManifest, TrainingConfig, run_identity
from training import checkpoint_io
from training.checkpoint_io import load_tensors
from training.data import Built, TrainingDataError
from training.gate import SCORE, Decision, as_asked, decide, evaluate_retrieval
from training.loader import LoadedCheckpoint, load_checkpoint, load_checkpoint_dir
from training.registry import DraftFields, Registry, publish
from training.trainer import model_spec, train_and_publish

DECISION_JSON = "decision.json"
STAGED = "staged"


@dataclass
class RunResult:
    run_dir: Path
    staged: CheckpointManifest | None  # None: declined earlier, not trained again
    decision: Decision
    published: CheckpointManifest | None  # None: declined


def config_digest(config: TrainingConfig) -> str:
    text = json.dumps(run_identity(config.model_dump(mode="json")), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:10]


def run_dir_for(root: Path, config: TrainingConfig, dataset_id: str, parent: str | None) -> Path:
    return root / f"{dataset_id}-{config_digest(config)}-{parent or 'scratch'}"


def load_parent(registry: str | Path, version: str, cache: Path) -> LoadedCheckpoint:
    return load_checkpoint(registry, version, cache)


def parent_networks(parent: LoadedCheckpoint) -> dict[str, nn.Module]:
    """The networks a parent version starts: its encoders, and its rotation network where it
    has one (a network it lacks starts from scratch or its configured weights)."""
    nets = {"vision": parent.vision, "tactile": parent.tactile, "rotation": parent.rotation}
    return {name: net for name, net in nets.items() if net is not None}


def check_continuable(parent: CheckpointManifest, config: TrainingConfig) -> None:
    """The parent's networks must have the shapes this configuration trains (a rotation network
    the parent lacks is trained from scratch)."""
    have = parent.model
    want = model_spec(config, with_rotation=config.rotation.enabled)
    names = ["backbone", "embed_dim", "input_size"]
    if have.rotation_backbone is not None and want.rotation_backbone is not None:
        names += ["rotation_kind", "rotation_backbone", "rotation_bins"]
        names += [
            "rotation_map_channels" if want.rotation_kind == "turn_scan" else "rotation_hidden"
        ]
    for name in names:
        if getattr(have, name) != getattr(want, name):
            raise TrainingDataError(
                f"version {parent.version} has {name} {getattr(have, name)!r}, the "
                f"configuration says {getattr(want, name)!r}; continue with the same settings "
                "or use another registry"
            )


def _declined_before(run_dir: Path) -> Decision | None:
    path = run_dir / DECISION_JSON
    if not path.is_file():
        return None
    saved: dict[str, Any] = json.loads(path.read_text())
    decision = Decision(**saved)
    return None if decision.publish else decision


def train_version(
    config: TrainingConfig,
    built: Built,
    registry: str | Path,
    runs_root: Path,
    *,
    parent: LoadedCheckpoint | None = None,
    tolerance: float = 0.0,
    gated: bool = True,
    token: str | None = None,
) -> RunResult:
    """Train on ``built`` (from ``parent``'s weights when given) and publish unless it regressed
    against ``parent`` on the same held-out rounds; ``gated=False`` publishes either way (the
    user asked for this continuation), the parent's score still measured and recorded."""
    parent_version = parent.manifest.version if parent is not None else None
    run_dir = run_dir_for(runs_root, config, built.manifest.id, parent_version)
    declined = _declined_before(run_dir) if gated else None
    if declined is not None:
        return RunResult(run_dir, None, declined, None)
    initial = None
    if parent is not None:
        check_continuable(parent.manifest, config)
        initial = {name: net.state_dict() for name, net in parent_networks(parent).items()}
    staged = train_and_publish(
        config,
        built.data,
        run_dir,
        run_dir / STAGED,
        parent_version=parent_version,
        initial=initial,
    )
    assert staged is not None  # one process: always rank 0
    staged_dir = run_dir / STAGED / staged.version
    candidate = load_checkpoint_dir(staged_dir)
    val = built.data.pairs_val
    assert val is not None
    protocol, size = config.validation, config.encoder.input_size
    candidate_metrics = evaluate_retrieval(candidate.vision, candidate.tactile, val, protocol, size)
    parent_metrics = None
    if parent is not None:
        parent_metrics = evaluate_retrieval(parent.vision, parent.tactile, val, protocol, size)
    if gated:
        decision = decide(parent_metrics, candidate_metrics, tolerance)
    else:
        decision = as_asked(parent_metrics, candidate_metrics)
    checkpoint_io.atomic_write_json(run_dir / DECISION_JSON, asdict(decision))
    if not decision.publish:
        return RunResult(run_dir, staged, decision, None)
    metrics = {**staged.metrics, SCORE: decision.candidate}
    if decision.parent is not None:
        metrics[f"parent_{SCORE}"] = decision.parent  # the parent on this version's held-out set
    fields = DraftFields(
        run_id=staged.run_id,
        model=staged.model.model_dump(),
        parent_version=parent_version,
        dataset=staged.dataset.model_dump(mode="json"),
        training_config=staged.training_config,
        metrics=metrics,
        code_version=staged.code_version,
        initialisation={
            k: v.model_dump(exclude_none=True) for k, v in staged.initialisation.items()
        },
    )
    networks = {name: load_tensors(staged_dir / file) for name, file in staged.networks.items()}
    return RunResult(run_dir, staged, decision, publish(registry, networks, fields, token=token))


def latest_manifest(registry: str | Path) -> CheckpointManifest | None:
    """The registry's latest version, or None when nothing is published yet."""
    from training.registry import open_source

    if isinstance(registry, Path) and not registry.exists():
        return None  # publishing creates it
    source = open_source(registry)
    listing = source.listing()
    if listing.latest is None:
        return None
    return source.manifest(listing.latest)


def check_registry(registry: str | Path) -> None:
    """A user mistake (a file, an unreachable URL) fails now, not after an hour of training."""
    if isinstance(registry, Path):
        if registry.exists() and not registry.is_dir():
            raise TrainingDataError(f"the registry {registry} is a file, not a directory")
        stray = registry.is_dir() and any(registry.iterdir())
        if stray and not Registry(registry).versions() and not (registry / ".lock").exists():
            raise TrainingDataError(
                f"{registry} is a non-empty directory that is not a checkpoint registry"
            )
        return
    latest_manifest(registry)
