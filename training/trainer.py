"""The trainer core: any torch Dataset that follows :mod:`training.data_contract` in, a published
checkpoint version out.

One run = the contrastive phase (vision + tactile encoders, InfoNCE) then the rotation phase
(rotation network, cross-entropy over N_b bins), each with Adam, exponential learning-rate decay
per epoch, gradient clipping, mixed precision on CUDA only, DDP when launched by ``torchrun``;
then rank 0 publishes one version with the validation metrics and the data's lineage.

Resuming: each phase writes its state (networks, optimiser, schedule, scaler, RNG, position in
the epoch) every ``state_every_steps`` steps and at each epoch end, atomically
(:mod:`training.checkpoint_io`). Run the same command again after a kill and it continues from
the last state: the batches of an epoch come from a permutation seeded by (seed, epoch), so the
remaining batches are exactly those the killed run had not done. Augmentation randomness inside
a dataset is not replayed. A finished phase is marked done and skipped; publishing twice is a
no-op in the registry (the run id), so a kill at any point never yields two versions.
"""

from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from torch import nn
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader, Dataset, Sampler
from tqdm import tqdm  # type: ignore[import-untyped]

from dataset.paste import with_pasted
from schemas.errors import SsvtpError
from schemas.training import (
    CheckpointManifest,
    Initialisation,
    ModelSpec,
    OptimConfig,
    TrainingConfig,
    run_identity,
)
from training import checkpoint_io
from training.data_contract import (
    BatchContractError,
    PairBatch,
    check_pair_batch,
    check_rotation_batch,
)
from training.distributed import DistContext, gather_with_grad, init_distributed, shutdown
from training.losses import ContrastiveLoss, local_gap_spread, squared_modality_gap
from training.metrics import embed_pairs, rotation_accuracy, sampled_retrieval
from training.models import build_encoders
from training.momentum import MomentumKeys
from training.registry import DraftFields, publish
from training.rotation import build_rotation_net, predicted_bins, rotation_loss

RUN_JSON = "run.json"
PUBLISHED_JSON = "published.json"
METRICS_CSV = "metrics.csv"


class TrainingError(SsvtpError):
    """Training cannot start or continue; the message says why."""


# --- batches: a seeded permutation per epoch, split over ranks --------------------------------


class EpochBatches(Sampler[list[int]]):
    """This rank's share of each global batch of a seeded per-epoch permutation.

    The incomplete last global batch is dropped (a batch of one has a trivial InfoNCE loss); a
    dataset smaller than one batch makes a single batch of all it has.

    With ``groups`` (each sample's collection round) and ``same_round_share`` > 0, that share
    of every global batch comes from one round, drawn in proportion to what it has not yet given
    to a same-round share, the rest from the permutation; no sample comes twice in an epoch, so
    the last batches of an epoch, when rounds run short, hold fewer pairs of one round. A random
    batch of 256 from 60 surfaces seldom holds two pairs of one thread, so nothing in the loss
    tells a knot from the thread it is tied in, or a towel's corner from its edge: pairs of one
    surface are the negatives that do. With ``positions`` (each sample's tactile x, y) and
    ``neighbours`` > 1, the round's share is made of clusters of that many spatial neighbours
    (a sample of the permutation and its nearest unused ones), so the pairs beside a knot, on
    its own thread and cloth, are among its negatives.
    """

    def __init__(
        self,
        length: int,
        batch_size: int,
        seed: int,
        context: DistContext,
        groups: Sequence[int] | None = None,
        same_round_share: float = 0.0,
        positions: Sequence[tuple[float, float]] | None = None,
        neighbours: int = 0,
    ) -> None:
        self.length, self.seed, self.context = length, seed, context
        global_batch = min(batch_size, length) // context.world * context.world
        if global_batch < context.world or global_batch < 2:
            raise TrainingError(
                f"{length} samples cannot make a batch of at least 2 on each of "
                f"{context.world} ranks"
            )
        if groups is not None and len(groups) != length:
            raise ValueError(f"{len(groups)} group labels for {length} samples")
        if positions is not None and len(positions) != length:
            raise ValueError(f"{len(positions)} positions for {length} samples")
        self.global_batch = global_batch
        self.local_batch = global_batch // context.world
        self.same_round = round(same_round_share * global_batch) if groups else 0
        self.groups = list(groups) if groups is not None else None
        self.positions = np.asarray(positions, np.float64) if positions is not None else None
        self.neighbours = neighbours if self.positions is not None else 0
        self.epoch, self.start = 0, 0

    def steps_per_epoch(self) -> int:
        return self.length // self.global_batch

    def set_epoch(self, epoch: int, start_step: int = 0) -> None:
        self.epoch, self.start = epoch, start_step

    def __len__(self) -> int:
        return self.steps_per_epoch() - self.start

    def _global_batches(self, generator: torch.Generator) -> list[list[int]]:
        order = torch.randperm(self.length, generator=generator).tolist()
        steps = self.steps_per_epoch()
        if not self.same_round or self.groups is None:
            size = self.global_batch
            return [order[k * size : (k + 1) * size] for k in range(steps)]
        left: dict[int, list[int]] = {}
        for index in order:  # each round's samples in the permutation's order
            left.setdefault(self.groups[index], []).append(index)
        rounds = sorted(left)
        used: set[int] = set()
        # every sample the permutation passes is used, so the unused ones all lie ahead of it
        # and steps * global_batch <= length: it cannot run out within the epoch
        rest = iter(order)
        batches = []
        for _ in range(steps):
            sizes = torch.tensor([float(len(left[r])) for r in rounds])
            pick = rounds[int(torch.multinomial(sizes + 1e-9, 1, generator=generator))]
            fresh = [i for i in left[pick] if i not in used]  # what the rest has not taken
            if self.neighbours:
                batch, left[pick] = self._clusters(fresh)
            else:
                batch, left[pick] = fresh[: self.same_round], fresh[self.same_round :]
            used.update(batch)
            while len(batch) < self.global_batch:
                index = next(rest)
                if index not in used:
                    batch.append(index)
                    used.add(index)
            batches.append(batch)
        return batches

    def _clusters(self, fresh: list[int]) -> tuple[list[int], list[int]]:
        """The round's share as clusters: the next sample of the permutation and its
        ``neighbours - 1`` nearest unused ones, until the share is full; and what is left."""
        assert self.positions is not None
        chosen: list[int] = []
        remaining = list(fresh)
        while remaining and len(chosen) < self.same_round:
            seed, others = remaining[0], np.asarray(remaining[1:], np.int64)
            size = min(self.neighbours, self.same_round - len(chosen)) - 1
            distance = np.linalg.norm(self.positions[others] - self.positions[seed], axis=1)
            near = set(others[np.argsort(distance, kind="stable")[:size]].tolist())
            chosen += [seed, *(i for i in remaining[1:] if i in near)]
            remaining = [i for i in remaining[1:] if i not in near]
        return chosen, remaining

    def __iter__(self) -> Iterator[list[int]]:
        generator = torch.Generator().manual_seed(self.seed * 1_000_003 + self.epoch)
        batches = self._global_batches(generator)
        rank = self.context.rank
        for step in range(self.start, self.steps_per_epoch()):
            first = rank * self.local_batch
            yield batches[step][first : first + self.local_batch]


# --- the two phases ---------------------------------------------------------------------------


class Phase(Protocol):
    name: str
    networks: dict[str, nn.Module]  # published
    extras: dict[str, nn.Module]  # trained and resumed, not published (a learnable scale)

    def loss(
        self, batch: Any, wrapped: Mapping[str, nn.Module], ctx: DistContext
    ) -> torch.Tensor: ...

    def validate(self, dataset: Dataset[Any], ctx: DistContext) -> dict[str, float]: ...


def _to(batch: Mapping[str, Any], device: torch.device) -> dict[str, Any]:
    return {
        k: v.to(device, non_blocking=True) if isinstance(v, torch.Tensor) else v
        for k, v in batch.items()
    }


def _eval_batches(dataset: Dataset[Any], batch_size: int, workers: int) -> DataLoader[Any]:
    return DataLoader(dataset, batch_size=batch_size, shuffle=False, num_workers=workers)


@dataclass
class ContrastivePhase:
    config: TrainingConfig
    name: str = "contrastive"
    networks: dict[str, nn.Module] = field(default_factory=dict)
    extras: dict[str, nn.Module] = field(default_factory=dict)
    init_weights: bool = True  # False: a parent's weights follow (no pretrained load, no notice)
    momentum: MomentumKeys | None = field(default=None, init=False)  # MoCo's, with a queue
    dense: bool = field(default=False, init=False)  # the dense cross-modal term is on

    def __post_init__(self) -> None:
        vision, tactile = build_encoders(self.config.encoder, self.init_weights)
        encoders = {"vision": vision, "tactile": tactile}
        self.networks = dict(encoders)
        loss = self.config.loss
        self.own_self_head = {m: loss.self_head(m) > 0 for m in encoders}
        self.dense = loss.dense_weight > 0
        for modality, encoder in encoders.items():
            if self.own_self_head[modality] or self.dense:
                encoder.trunk_and_head()  # refuses, now, a backbone without pooled features
        self.extras = {"loss": ContrastiveLoss(loss, tactile.feature_width, vision.feature_width)}
        if loss.queue_size:
            self.momentum = MomentumKeys(
                encoders, loss.queue_size, loss.queue_momentum, self.config.encoder.embed_dim
            )
            self.extras["momentum"] = self.momentum

    def loss(self, batch: Any, wrapped: Mapping[str, nn.Module], ctx: DistContext) -> torch.Tensor:
        pair = check_pair_batch(batch, self.config.encoder.input_size)
        if self.config.loss.needs_correspondence and "correspondence" not in pair:
            option = "dense_weight" if self.dense else "paste_share"
            raise BatchContractError(
                f"[training.loss] {option} is set but the batch carries no 'correspondence' "
                "(where each tactile point lies in the vision view): the dataset must give it"
            )
        pasted = None
        if self.config.loss.paste_share > 0:
            pair, pasted = self._with_pasted(pair, ctx)
        correspondence = pair.get("correspondence")
        v, v2, v_pooled, v_map = self._embed(
            "vision", pair["vision"], pair.get("vision_2"), wrapped, ctx, self.dense
        )
        t, t2, t_pooled, t_map = self._embed(
            "tactile", pair["tactile"], pair.get("tactile_2"), wrapped, ctx, self.dense
        )
        queued = self._queued(pair, ctx)
        # one process only (check_single_process_terms): the maps are this rank's, not gathered
        dense = None
        if correspondence is not None and v_map is not None and t_map is not None:
            dense = (v_map, t_map, correspondence.to(ctx.device, non_blocking=True))
        loss: torch.Tensor = self.extras["loss"](
            v,
            t,
            t2,
            t_pooled,
            vision_2=v2,
            vision_features=v_pooled,
            queued=queued,
            dense=dense,
            pasted=pasted,
        )
        if self.momentum is not None and queued is not None:
            keys, _ = queued
            self.momentum.enqueue({"vision": keys[0], "tactile": keys[1]})
        return loss

    def _with_pasted(self, pair: PairBatch, ctx: DistContext) -> tuple[PairBatch, torch.Tensor]:
        """The batch with its pasted pairs appended (:mod:`dataset.paste`), on the device, and
        (P, 2) rows: each pasted pair's and the pair it was made from (one process's batch:
        :func:`check_single_process_terms`)."""
        loss = self.config.loss
        vision, tactile, geometry, recipients = with_pasted(
            pair["vision"].to(ctx.device, non_blocking=True),
            pair["tactile"].to(ctx.device, non_blocking=True),
            pair["correspondence"].to(ctx.device, non_blocking=True),
            loss.paste_share,
            loss.paste_radius_mm,
            salient=loss.paste_from == "salient",
            relief_only=loss.paste_content == "relief",
            strongest=loss.paste_donors == "strongest",
        )
        own = len(pair["vision"])
        rows = torch.arange(own, own + len(recipients), device=recipients.device)
        pasted = torch.stack([rows, recipients], 1)
        return {"vision": vision, "tactile": tactile, "correspondence": geometry}, pasted

    def _queued(
        self, pair: PairBatch, ctx: DistContext
    ) -> tuple[tuple[torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor]] | None:
        """MoCo's keys of the batch (from every rank) and the queues before it, or None."""
        momentum = self.momentum
        if momentum is None:
            return None
        views = {
            "vision": pair["vision"].to(ctx.device, non_blocking=True),
            "tactile": pair["tactile"].to(ctx.device, non_blocking=True),
        }
        found = momentum.keys(self.networks, views)
        keys = (gather_with_grad(found["vision"], ctx), gather_with_grad(found["tactile"], ctx))
        return keys, (momentum.queue("vision"), momentum.queue("tactile"))

    def _embed(
        self,
        modality: str,
        views: torch.Tensor,
        second: torch.Tensor | None,
        wrapped: Mapping[str, nn.Module],
        ctx: DistContext,
        maps: bool = False,
    ) -> tuple[
        torch.Tensor,
        torch.Tensor | None,
        tuple[torch.Tensor, torch.Tensor] | None,
        torch.Tensor | None,
    ]:
        """One modality's embeddings gathered from every rank (the loss is the global batch's,
        as on one GPU), with its second views' embeddings, or the pooled features of both
        views where that modality's self term has a head of its own; with ``maps`` last this
        rank's trunk feature maps of the first views (the dense term's)."""
        pooled = second is not None and self.own_self_head[modality]
        # the second views are smaller than the first: appended by the encoder, one forward call
        out = wrapped[modality](
            views.to(ctx.device, non_blocking=True),
            None if second is None else second.to(ctx.device, non_blocking=True),
            pooled=pooled,
            maps=maps,
        )
        parts = out if isinstance(out, tuple) else (out,)
        embedded = parts[0]
        features = parts[1] if pooled else None
        trunk_map = parts[-1] if maps else None
        n = len(views)
        first = gather_with_grad(embedded[:n], ctx)
        if features is not None:
            pooled_pair = (gather_with_grad(features[:n], ctx), gather_with_grad(features[n:], ctx))
            return first, None, pooled_pair, trunk_map
        if second is not None:
            return first, gather_with_grad(embedded[n:], ctx), None, trunk_map
        return first, None, None, trunk_map

    @torch.no_grad()
    def validate(self, dataset: Dataset[Any], ctx: DistContext) -> dict[str, float]:
        batches = _eval_batches(dataset, 256, self.config.run.num_workers)
        v, t = embed_pairs(
            self.networks["vision"],
            self.networks["tactile"],
            batches,
            self.config.encoder.input_size,
            ctx.device,
        )
        val = self.config.validation
        metrics = sampled_retrieval(v, t, val.candidates, val.draws, val.seed)
        if metrics:  # the offset between the two clouds, which InfoNCE does not see
            metrics["modality_gap"] = float(squared_modality_gap(v, t).sqrt())
            # and how far neighbourhoods stray from it, which local_gap_weight pulls on
            spread = local_gap_spread(v, t, self.config.loss.local_gap_neighbours)
            metrics["local_gap"] = float(spread.sqrt())
        return metrics


@dataclass
class RotationPhase:
    config: TrainingConfig
    name: str = "rotation"
    networks: dict[str, nn.Module] = field(default_factory=dict)
    extras: dict[str, nn.Module] = field(default_factory=dict)
    init_weights: bool = True  # as ContrastivePhase's

    def __post_init__(self) -> None:
        self.networks = {"rotation": build_rotation_net(self.config.rotation, self.init_weights)}

    def loss(self, batch: Any, wrapped: Mapping[str, nn.Module], ctx: DistContext) -> torch.Tensor:
        rot = check_rotation_batch(batch, self.config.rotation.bins, self.config.encoder.input_size)
        logits = wrapped["rotation"](
            rot["vision"].to(ctx.device, non_blocking=True),
            rot["tactile"].to(ctx.device, non_blocking=True),
        )
        label = rot["label"].to(ctx.device)
        return rotation_loss(logits, label, self.config.rotation.period_deg)

    @torch.no_grad()
    def validate(self, dataset: Dataset[Any], ctx: DistContext) -> dict[str, float]:
        """Accuracy on the network's own circle (the half turn for ``period_deg = 180``)."""
        net, rotation = self.networks["rotation"], self.config.rotation
        predicted, labels = [], []
        circle = rotation.bins  # the half turn's, once a batch says so
        for batch in _eval_batches(dataset, 256, self.config.run.num_workers):
            rot = check_rotation_batch(batch, rotation.bins, self.config.encoder.input_size)
            logits = net(rot["vision"].to(ctx.device), rot["tactile"].to(ctx.device))
            best, label, circle = predicted_bins(logits.cpu(), rot["label"], rotation.period_deg)
            predicted.append(best)
            labels.append(label)
        if not predicted:
            return {}
        return rotation_accuracy(torch.cat(predicted), torch.cat(labels), circle)


# --- metrics out ------------------------------------------------------------------------------


class MetricsLog:
    """Long-format CSV (time, phase, epoch, step, split, metric, value), appended across resumes;
    TensorBoard event files too when ``torch.utils.tensorboard`` imports (it needs the separate
    ``tensorboard`` package, which this project does not depend on)."""

    _told = False

    def __init__(self, run_dir: Path, enabled: bool) -> None:
        self.enabled = enabled
        self.path = run_dir / METRICS_CSV
        self.writer: Any = None
        if not enabled:
            return
        try:
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(str(run_dir / "tensorboard"))
        except ImportError:
            if not MetricsLog._told:
                MetricsLog._told = True
                print(
                    f"ssvtp train: TensorBoard is not installed; metrics go to {self.path} only",
                    file=sys.stderr,
                    flush=True,
                )

    def log(
        self, phase: str, epoch: int, step: int, split: str, values: Mapping[str, float]
    ) -> None:
        if not self.enabled or not values:
            return
        new = not self.path.exists()
        with self.path.open("a", newline="") as stream:
            writer = csv.writer(stream)
            if new:
                writer.writerow(["time_unix", "phase", "epoch", "step", "split", "metric", "value"])
            now = f"{time.time():.3f}"
            for name, value in values.items():
                writer.writerow([now, phase, epoch, step, split, name, f"{value:.6g}"])
        if self.writer is not None:
            for name, value in values.items():
                self.writer.add_scalar(f"{phase}/{split}/{name}", value, step)
            self.writer.flush()

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


# --- the loop ---------------------------------------------------------------------------------


@dataclass
class PhaseResult:
    metrics: dict[str, float]
    losses: list[float]  # mean training loss per epoch, as logged
    steps: int


def _params(phase: Phase) -> list[nn.Parameter]:
    modules = [*phase.networks.values(), *phase.extras.values()]
    return [p for m in modules for p in m.parameters() if p.requires_grad]


def _state_tensors(
    phase: Phase, optimizer: torch.optim.Optimizer, scaler: torch.amp.GradScaler
) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    tensors: dict[str, torch.Tensor] = {}
    for name, module in {**phase.networks, **phase.extras}.items():
        for key, value in module.state_dict().items():
            tensors[f"model.{name}.{key}"] = value
    optim_tensors, optim_rest = checkpoint_io.split_state_dict(optimizer.state_dict(), "optim")
    scaler_tensors, scaler_rest = checkpoint_io.split_state_dict(scaler.state_dict(), "scaler")
    tensors.update(optim_tensors)
    tensors.update(scaler_tensors)
    tensors["rng.torch"] = torch.get_rng_state()
    return tensors, {"optimizer": optim_rest, "scaler": scaler_rest}


def network_state(tensors: Mapping[str, torch.Tensor], name: str) -> dict[str, torch.Tensor]:
    """The state dict of network (or loss extra) ``name`` among a training state file's tensors."""
    prefix = f"model.{name}."
    return {k[len(prefix) :]: v for k, v in tensors.items() if k.startswith(prefix)}


def _restore(
    phase: Phase,
    optimizer: torch.optim.Optimizer,
    scaler: torch.amp.GradScaler,
    tensors: Mapping[str, torch.Tensor],
    info: Mapping[str, Any],
) -> None:
    for name, module in {**phase.networks, **phase.extras}.items():
        module.load_state_dict(network_state(tensors, name))
    optimizer.load_state_dict(checkpoint_io.join_state_dict(info["optimizer"], tensors))
    scaler_state = checkpoint_io.join_state_dict(info["scaler"], tensors)
    if scaler_state:  # a disabled scaler (CPU) saves {} and refuses to load it
        scaler.load_state_dict(scaler_state)
    torch.set_rng_state(tensors["rng.torch"])


def fit(
    phase: Phase,
    train_data: Dataset[Any],
    val_data: Dataset[Any] | None,
    optim: OptimConfig,
    config: TrainingConfig,
    state_dir: Path,
    ctx: DistContext,
    log: MetricsLog,
    initial: Mapping[str, Mapping[str, torch.Tensor]] | None = None,
    max_steps: int | None = None,
) -> PhaseResult:
    """Train one phase to ``optim.epochs`` epochs (resuming from ``state_dir``), validate, and
    return the last validation metrics. ``max_steps`` stops early (benchmarks)."""
    run = config.run
    for module in [*phase.networks.values(), *phase.extras.values()]:
        module.to(ctx.device)
    params = _params(phase)
    optimizer = torch.optim.Adam(params, lr=optim.lr, weight_decay=optim.weight_decay)
    use_amp = run.amp and ctx.device.type == "cuda"
    scaler = torch.amp.GradScaler("cuda", enabled=use_amp)
    sampler = EpochBatches(
        len(train_data),  # type: ignore[arg-type]
        optim.batch_size,
        run.seed,
        ctx,
        groups=getattr(train_data, "groups", None),
        same_round_share=optim.same_round_share,
        positions=getattr(train_data, "positions", None),
        neighbours=optim.same_round_neighbours,
    )

    epoch, start_step, global_step = 0, 0, 0
    losses: list[float] = []
    saved = checkpoint_io.load_training_state(state_dir)
    if saved is not None:
        tensors, info = saved
        _restore(phase, optimizer, scaler, tensors, info)
        epoch, start_step, global_step = info["epoch"], info["step_in_epoch"], info["global_step"]
        losses = list(info.get("losses", []))
        if info.get("done"):
            return PhaseResult(dict(info["metrics"]), losses, global_step)
        if ctx.is_main:
            print(
                f"ssvtp train: {phase.name}: resuming at epoch {epoch + 1}, step {start_step} "
                f"of {sampler.steps_per_epoch()} (global step {global_step})",
                file=sys.stderr,
                flush=True,
            )
    elif initial:
        for name, module in phase.networks.items():
            if name in initial:
                module.load_state_dict(initial[name])

    # the schedule is a pure function of the epoch: rebuilt, not restored, so it cannot drift
    def set_lr(for_epoch: int) -> None:
        for group in optimizer.param_groups:
            group["lr"] = optim.lr * optim.lr_gamma**for_epoch

    wrapped: dict[str, nn.Module] = dict(phase.networks)
    if ctx.active:
        device_ids = [ctx.device.index] if ctx.device.type == "cuda" else None
        wrapped = {
            n: DistributedDataParallel(m, device_ids=device_ids) for n, m in phase.networks.items()
        }
    loader = DataLoader(
        train_data,
        batch_sampler=sampler,
        num_workers=run.num_workers,
        pin_memory=ctx.device.type == "cuda",
        persistent_workers=False,
    )

    def save(done: bool = False, metrics: Mapping[str, float] | None = None) -> None:
        if not ctx.is_main:
            return
        tensors, rest = _state_tensors(phase, optimizer, scaler)
        info = {
            **rest,
            "phase": phase.name,
            "epoch": epoch,
            "step_in_epoch": start_step,
            "global_step": global_step,
            "losses": losses,
            "done": done,
            "metrics": dict(metrics or {}),
        }
        checkpoint_io.save_training_state(state_dir, global_step, tensors, info)

    metrics: dict[str, float] = {}
    steps_per_epoch = sampler.steps_per_epoch()
    while epoch < optim.epochs:
        set_lr(epoch)
        for module in [*phase.networks.values(), *phase.extras.values()]:
            module.train()
        sampler.set_epoch(epoch, start_step)
        # new augmentations each epoch for datasets that draw them per (seed, epoch, index)
        set_data_epoch = getattr(train_data, "set_epoch", None)
        if callable(set_data_epoch):
            set_data_epoch(epoch)
        bar = tqdm(
            loader,
            total=steps_per_epoch,
            initial=start_step,
            desc=f"{phase.name} {epoch + 1}/{optim.epochs}",
            disable=not (run.progress and ctx.is_main),
            leave=False,
            mininterval=0.5,
            file=sys.stderr,
        )
        running, count = 0.0, 0
        for batch in bar:
            with torch.autocast(device_type=ctx.device.type, dtype=torch.float16, enabled=use_amp):
                loss = phase.loss(batch, wrapped, ctx)
            value = float(loss.detach())
            if not math.isfinite(value):
                raise TrainingError(
                    f"{phase.name}: the loss became {value} at step {global_step}; lower the "
                    "learning rate or check the data"
                )
            optimizer.zero_grad(set_to_none=True)
            scaled: torch.Tensor = scaler.scale(loss)
            scaled.backward()  # type: ignore[no-untyped-call]
            scaler.unscale_(optimizer)
            grad_norm = float(nn.utils.clip_grad_norm_(params, optim.grad_clip))
            scaler.step(optimizer)
            scaler.update()
            global_step += 1
            start_step += 1
            running += value
            count += 1
            bar.set_postfix(loss=f"{value:.4f}", refresh=False)
            if global_step % run.log_every_steps == 0:
                log.log(
                    phase.name, epoch, global_step, "train", {"loss": value, "grad_norm": grad_norm}
                )
            if global_step % run.state_every_steps == 0:
                save()
            if max_steps is not None and global_step >= max_steps:
                # a benchmark's cut: no validation, no state, the phase is not marked done
                bar.close()
                return PhaseResult({}, losses, global_step)
        bar.close()
        epoch_loss = running / max(count, 1)
        if count:
            losses.append(epoch_loss)
        epoch += 1
        start_step = 0
        summary: dict[str, float] = {
            "epoch_loss": epoch_loss,
            "lr": optimizer.param_groups[0]["lr"],
        }
        loss_module = phase.extras.get("loss")
        if isinstance(loss_module, ContrastiveLoss):
            summary["logit_scale"] = float(loss_module.scale().detach())
        log.log(phase.name, epoch, global_step, "train", summary)
        last = epoch >= optim.epochs
        if val_data is not None and (epoch % config.validation.every_epochs == 0 or last):
            metrics = _validate(phase, val_data, ctx)
            log.log(phase.name, epoch, global_step, "val", metrics)
        save()
    if val_data is not None and not metrics:
        metrics = _validate(phase, val_data, ctx)
    save(done=True, metrics=metrics)
    ctx.barrier()
    return PhaseResult(metrics, losses, global_step)


def _validate(phase: Phase, val_data: Dataset[Any], ctx: DistContext) -> dict[str, float]:
    if not ctx.is_main:
        return {}
    modules = [*phase.networks.values(), *phase.extras.values()]
    for module in modules:
        module.eval()
    try:
        return phase.validate(val_data, ctx)
    finally:
        for module in modules:
            module.train()


# --- a whole run ------------------------------------------------------------------------------


@dataclass(frozen=True)
class TrainingData:
    """The datasets of one run; rotation ones may be None (no rotation network then)."""

    pairs_train: Dataset[Any]
    pairs_val: Dataset[Any] | None = None
    rotation_train: Dataset[Any] | None = None
    rotation_val: Dataset[Any] | None = None
    lineage: Mapping[str, Any] = field(default_factory=dict)  # schemas.training.DatasetLineage


def code_version() -> str:
    try:
        base = version("ssvtp")
    except PackageNotFoundError:
        base = "0.0.0+unknown"
    try:
        repo = Path(__file__).resolve().parents[1]
        commit = subprocess.run(
            ["git", "-C", str(repo), "rev-parse", "--short=12", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(repo), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
        return f"{base}+g{commit}{'.dirty' if dirty else ''}"
    except (OSError, subprocess.SubprocessError):
        return base


def _run_id(run_dir: Path, config: TrainingConfig, ctx: DistContext) -> str:
    """The run's id, created on its first start; a resume with another config is refused."""
    path = run_dir / RUN_JSON
    wanted = run_identity(config.model_dump(mode="json"))
    if ctx.is_main and not path.exists():
        run_dir.mkdir(parents=True, exist_ok=True)
        checkpoint_io.atomic_write_json(path, {"run_id": uuid.uuid4().hex, "config": wanted})
    ctx.barrier()
    saved = json.loads(path.read_text())
    if run_identity(saved["config"]) != wanted:
        raise TrainingError(
            f"{run_dir} holds a run with another training configuration; resume it with the "
            "same configuration or choose a new run directory"
        )
    return str(saved["run_id"])


def model_spec(config: TrainingConfig, with_rotation: bool) -> ModelSpec:
    return ModelSpec(
        backbone=config.encoder.backbone,
        embed_dim=config.encoder.embed_dim,
        input_size=config.encoder.input_size,
        rotation_backbone=config.rotation.backbone if with_rotation else None,
        rotation_bins=config.rotation.bins if with_rotation else None,
        rotation_hidden=config.rotation.hidden if with_rotation else None,
        rotation_kind=config.rotation.kind,
        rotation_map_channels=config.rotation.map_channels if with_rotation else None,
        rotation_period_deg=config.rotation.period_deg,
        tactile_contact_gain=config.encoder.contact_gain,
    )


def initialisation(
    networks: Mapping[str, nn.Module],
    initial: Mapping[str, Mapping[str, torch.Tensor]] | None,
    parent_version: str | None,
) -> dict[str, dict[str, Any]]:
    """network -> where its weights started: the parent's (``initial``), else what its
    construction loaded (:mod:`training.pretrained`)."""
    out: dict[str, dict[str, Any]] = {}
    for name, module in networks.items():
        record: Initialisation | None = getattr(module, "initialisation", None)
        if initial and name in initial:
            record = Initialisation(source="parent", name=parent_version)
        if record is not None:
            out[name] = record.model_dump(exclude_none=True)
    return out


def check_queue_fits(config: TrainingConfig, train_pairs: int) -> None:
    """Refuse a MoCo queue that would still hold a pair's key from the previous epoch when the
    pair comes round again: its own earlier key would be scored as a negative."""
    queue, batch = config.loss.queue_size, config.optim.batch_size
    if queue and queue + batch > train_pairs:
        raise TrainingError(
            f"[training.loss] queue_size = {queue} with batch {batch} needs more than "
            f"{queue + batch} training pairs (this dataset has {train_pairs}): a pair would meet "
            f"its own key of the last epoch as a negative; use a queue of at most "
            f"{max(train_pairs - batch, 0)}"
        )


def check_single_process_terms(config: TrainingConfig, ctx: DistContext) -> None:
    """Refuse under torchrun the terms made of one rank's batch: the dense term (computed on
    each rank's own cells, its heads, which DDP does not wrap, would drift apart from rank to
    rank) and the pasted pairs' margin and tactile term (their rows index one rank's batch, not the
    gathered one)."""
    if ctx.world <= 1:
        return
    why = {
        "dense_weight": "its heads would drift apart between ranks",
        "paste_margin": "its pasted rows index one rank's batch, not the gathered one",
        "paste_tactile_weight": "its pasted rows index one rank's batch, not the gathered one",
    }
    for option, reason in why.items():
        if getattr(config.loss, option) > 0:
            raise TrainingError(
                f"[training.loss] {option} trains on one process only, not on {ctx.world} "
                f"ranks ({reason}); run without torchrun or set it to 0"
            )


def train_and_publish(
    config: TrainingConfig,
    data: TrainingData,
    run_dir: Path,
    registry: str | Path,
    *,
    parent_version: str | None = None,
    initial: Mapping[str, Mapping[str, torch.Tensor]] | None = None,
    token: str | None = None,
    ctx: DistContext | None = None,
) -> CheckpointManifest | None:
    """Train both phases (resuming whatever ``run_dir`` holds) and publish one version.

    Returns the published manifest on rank 0, None on the other ranks. ``initial`` (network
    name -> state dict, e.g. the parent version's) seeds networks of a fresh run.
    """
    check_queue_fits(config, len(data.pairs_train))  # type: ignore[arg-type]
    own_ctx = ctx is None
    ctx = ctx or init_distributed()
    try:
        check_single_process_terms(config, ctx)
        torch.manual_seed(config.run.seed)
        if config.run.threads:
            torch.set_num_threads(config.run.threads)
        run_id = _run_id(run_dir, config, ctx)
        log = MetricsLog(run_dir, enabled=ctx.is_main)
        try:
            seeded = set(initial or {})  # networks a parent's weights start
            contrastive = ContrastivePhase(config, init_weights=not {"vision", "tactile"} <= seeded)
            result = fit(
                contrastive,
                data.pairs_train,
                data.pairs_val,
                config.optim,
                config,
                run_dir / "contrastive",
                ctx,
                log,
                initial,
            )
            networks = {n: m.state_dict() for n, m in contrastive.networks.items()}
            starts = dict(contrastive.networks)
            metrics = dict(result.metrics)
            if result.losses:
                metrics["train_loss_first_epoch"] = result.losses[0]
                metrics["train_loss_last_epoch"] = result.losses[-1]
            with_rotation = data.rotation_train is not None and config.rotation.publishes_network(
                from_parent="rotation" in seeded
            )
            if with_rotation:
                assert data.rotation_train is not None
                rotation = RotationPhase(config, init_weights="rotation" not in seeded)
                rot = fit(
                    rotation,
                    data.rotation_train,
                    data.rotation_val,
                    config.rotation.optim,
                    config,
                    run_dir / "rotation",
                    ctx,
                    log,
                    initial,
                )
                networks.update({n: m.state_dict() for n, m in rotation.networks.items()})
                starts.update(rotation.networks)
                metrics.update(rot.metrics)
        finally:
            log.close()
        if not ctx.is_main:
            return None
        fields = DraftFields(
            run_id=run_id,
            model=model_spec(config, with_rotation).model_dump(),
            parent_version=parent_version,
            dataset=dict(data.lineage),
            training_config=config.model_dump(mode="json"),
            metrics=metrics,
            code_version=code_version(),
            initialisation=initialisation(starts, initial, parent_version),
        )
        manifest = publish(registry, networks, fields, token=token)
        checkpoint_io.atomic_write_json(
            run_dir / PUBLISHED_JSON, {"version": manifest.version, "registry": str(registry)}
        )
        return manifest
    finally:
        if own_ctx:
            shutdown(ctx)


def set_threads_for_world() -> None:
    """One process per CPU slot: share the cores instead of oversubscribing them."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not torch.cuda.is_available():
        torch.set_num_threads(max(1, (os.cpu_count() or 1) // world))
