"""InfoNCE on the batch's vision x tactile similarity matrix, with a fixed or learnable scale.

logits = scale * V T^T for unit-norm rows V (vision) and T (tactile); pair i is row i of both,
so the targets are the diagonal. ``one_sided`` is the paper's formula, CE(logits, diag);
``symmetric`` is the authors' code, (CE(logits) + CE(logits^T)) / 2. See
:class:`schemas.training.LossConfig` for the defaults and why. With ``tactile_self_weight`` a
within-modality term is added: the same InfoNCE between each tactile view and a second view of
its image (SimCLR's), at the same scale: on the shared embedding, or with ``tactile_self_head``
on a projection head of its own from the tactile trunk's pooled features (SimCLR's and SLIP's
arrangement), which this module owns so that it is trained and resumed but never published.
``vision_self_weight`` and ``vision_self_head`` are the same term for the camera's views.
With ``queue_size`` (MoCo, :mod:`training.momentum`) the cross-modal term scores each query
against the momentum copies' keys of the batch and the other modality's queue instead.
With ``dense_weight`` a local cross-modal term is added (:func:`dense_info_nce`): each of a few
cells of the tactile trunk's feature map against the vision features at the same physical point,
among the other sampled cells of the batch, its own image's included, on projection heads of
their own (1 x 1 convolutions, DenseCL's arrangement) that this module owns and never publishes.
With ``paste_margin`` the logits of each pasted pair against the pair it was made from (its hard
negatives, :mod:`dataset.paste`) are raised by scale x margin before the softmax, CosFace's
additive margin on those entries alone: the loss then asks for that much cosine between the two,
where at a learned scale plain InfoNCE is content with a few hundredths.
With ``paste_tactile_weight`` the same pairs are held apart within the touch too
(:func:`pasted_tactile_hinge`): the anomaly detector compares tactile views with tactile views,
which the cross-modal margin reaches only through the camera.
With ``gap_weight`` the squared distance between the batch's mean vision and mean tactile
embeddings is added (:func:`squared_modality_gap`): InfoNCE is blind to an offset between the two
clouds, which the tasks' cross-modal comparisons are not. With ``local_gap_weight`` the spread
of the local gaps about it is added (:func:`local_gap_spread`): each pair's gap averaged over its
nearest neighbours in the batch, against the batch's, so that no kind of pair keeps an offset of
its own while the global gap stays free.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F  # noqa: N812
from torch import nn

from dataset.augment import normalised_grid
from schemas.training import LossConfig

# (pasted row, recipient row) pairs of a batch, and the cosine margin between them
HardPairs = tuple[torch.Tensor, float]


def with_margin(
    logits: torch.Tensor, hard: HardPairs | None, scale: torch.Tensor | float
) -> torch.Tensor:
    """``logits`` (queries x candidates, the batch's candidates first) with scale x margin added
    where a pasted pair meets its recipient, both ways: the pasted query against the
    recipient's candidate and the recipient's query against the pasted candidate."""
    if hard is None or hard[1] == 0 or len(hard[0]) == 0:
        return logits
    rows, margin = hard
    pasted, recipient = rows[:, 0], rows[:, 1]
    shift = torch.zeros_like(logits)
    shift[pasted, recipient] = 1.0
    shift[recipient, pasted] = 1.0
    return logits + shift * (scale * margin)


def info_nce(
    vision: torch.Tensor,
    tactile: torch.Tensor,
    scale: torch.Tensor | float,
    symmetric: bool,
    hard: HardPairs | None = None,
) -> torch.Tensor:
    """InfoNCE with pair i the positive of row i; ``hard``: pasted pairs' margins
    (:func:`with_margin`), which the transposed direction shares."""
    # in float32 whatever autocast did upstream: exp() of fp16 logits loses the small gaps
    logits = with_margin(scale * (vision.float() @ tactile.float().T), hard, scale)
    targets = torch.arange(logits.shape[0], device=logits.device)
    loss = F.cross_entropy(logits, targets)
    if symmetric:
        loss = (loss + F.cross_entropy(logits.T, targets)) / 2
    return loss


def queued_info_nce(
    queries: tuple[torch.Tensor, torch.Tensor],
    keys: tuple[torch.Tensor, torch.Tensor],
    queues: tuple[torch.Tensor, torch.Tensor],
    scale: torch.Tensor | float,
    symmetric: bool,
    hard: HardPairs | None = None,
) -> torch.Tensor:
    """MoCo's cross-modal InfoNCE: vision queries against the batch's tactile keys (pair i's
    the positive) and the tactile queue, and with ``symmetric`` tactile queries against the
    vision keys and queue. Each tuple is (vision, tactile); ``hard`` as :func:`info_nce`'s."""
    (q_v, q_t), (k_v, k_t), (bank_v, bank_t) = queries, keys, queues

    def one_way(q: torch.Tensor, k: torch.Tensor, bank: torch.Tensor) -> torch.Tensor:
        candidates = torch.cat([k.float(), bank.float()])
        logits = with_margin(scale * (q.float() @ candidates.T), hard, scale)
        return F.cross_entropy(logits, torch.arange(len(q), device=logits.device))

    loss = one_way(q_v, k_t, bank_t)
    if symmetric:
        loss = (loss + one_way(q_t, k_v, bank_v)) / 2
    return loss


def dense_info_nce(
    vision_map: torch.Tensor,
    tactile_map: torch.Tensor,
    correspondence: torch.Tensor,
    cells: int,
    scale: float,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Symmetric InfoNCE between tactile cells and the vision features at the same points.

    ``vision_map``, ``tactile_map``: projected trunk maps (B, D, h, w); ``correspondence``:
    (B, 2, 2, 3) from :func:`dataset.augment.pair_correspondence`. Of each pair, up to
    ``cells`` tactile cells are drawn among those on the gel whose point the vision view also
    shows; the vision map is sampled there (bilinear). Each drawn tactile cell's positive is its
    own point's vision feature, its negatives every other drawn point of the batch, those of its
    own image among them: a knot's cell must be told from its thread's. 0 where no cell is
    usable.
    """
    height, width = tactile_map.shape[-2:]
    grid = normalised_grid(height, width, tactile_map.device).flatten(0, 1)  # (hw, 3)
    geometry = correspondence.to(tactile_map.device, torch.float32)
    on_gel = (torch.einsum("nk,bjk->bnj", grid, geometry[:, 0]).abs() <= 1).all(-1)
    seen_at = torch.einsum("nk,bjk->bnj", grid, geometry[:, 1])  # (B, hw, 2)
    usable = on_gel & (seen_at.abs() <= 1).all(-1)
    draw = torch.rand(usable.shape, generator=generator, device=usable.device)
    draw = draw.masked_fill(~usable, -1.0)
    chosen = draw.topk(min(cells, height * width), dim=1).indices  # (B, k)
    kept = usable.gather(1, chosen)
    if not bool(kept.any()):
        return tactile_map.sum() * 0.0
    t_cells = tactile_map.flatten(2).transpose(1, 2)  # (B, hw, D)
    t_chosen = t_cells.gather(1, chosen.unsqueeze(-1).expand(-1, -1, t_cells.shape[-1]))
    where = seen_at.gather(1, chosen.unsqueeze(-1).expand(-1, -1, 2))  # (B, k, 2)
    v_chosen = F.grid_sample(
        vision_map.float(), where.unsqueeze(2), mode="bilinear", align_corners=False
    )  # (B, D, k, 1)
    v_chosen = v_chosen.squeeze(-1).transpose(1, 2)
    t_flat = F.normalize(t_chosen[kept].float(), dim=-1)
    v_flat = F.normalize(v_chosen[kept], dim=-1)
    return info_nce(t_flat, v_flat, scale, True)


def _dense_projection(features: int, width: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(features, features, 1), nn.ReLU(inplace=True), nn.Conv2d(features, width, 1)
    )


def _projection(features: int, width: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Linear(features, features), nn.ReLU(inplace=True), nn.Linear(features, width)
    )


def pasted_tactile_hinge(tactile: torch.Tensor, rows: torch.Tensor, ceiling: float) -> torch.Tensor:
    """The mean over ``rows`` ((P, 2): each pasted pair's row and its recipient's) of how far
    the two tactile embeddings' cosine similarity rises above ``ceiling``; 0 with no rows."""
    if len(rows) == 0:
        return tactile.new_zeros(())
    unit = tactile.float()  # the encoders' rows are unit-norm: the dot product is the cosine
    similarity = (unit[rows[:, 0]] * unit[rows[:, 1]]).sum(-1)
    return F.relu(similarity - ceiling).mean()


def squared_modality_gap(vision: torch.Tensor, tactile: torch.Tensor) -> torch.Tensor:
    """The squared distance between the mean rows of (B, d) ``vision`` and ``tactile``."""
    return (vision.float().mean(0) - tactile.float().mean(0)).pow(2).sum()


_ROW_BLOCK = 1024  # rows of a pairwise matrix built at once


def _neighbourhood_means(
    gap: torch.Tensor, where: torch.Tensor, queries: torch.Tensor, k: int
) -> torch.Tensor:
    """The mean gap over each query's ``k`` nearest pairs by ``where`` (a query is a row of
    ``where``, so its own pair is among them).

    A product with a fixed 1/k weight matrix, not ``gap[near].mean(1)``: the indexing's
    backward accumulates in an order that varies run to run at two or more threads."""
    with torch.no_grad():
        near = (queries @ where.T).topk(k, dim=1).indices
        weights = torch.zeros(len(queries), len(gap), device=gap.device)
        weights.scatter_(1, near, 1.0 / k)
    with torch.autocast(device_type=gap.device.type, enabled=False):  # the gaps stay float32
        return weights @ gap


def local_gap_spread(vision: torch.Tensor, tactile: torch.Tensor, neighbours: int) -> torch.Tensor:
    """The mean squared distance between each pair's local gap and the batch's gap.

    A pair's local gap is the mean of vision minus tactile over it and its ``neighbours - 1``
    nearest pairs of the batch, nearest by the cosine of the two embeddings' sum (detached: the
    neighbourhoods are where the pairs are, not something the term may move). It is 0 when every
    neighbourhood is offset as the whole batch is, whatever that offset.
    """
    gap = vision.float() - tactile.float()
    k = min(neighbours, gap.shape[0])
    with torch.no_grad():
        where = F.normalize(vision.float() + tactile.float(), dim=-1)
    # by blocks of rows: validation calls this on every held-out pair at once, so no B x B
    # matrix is built (a training batch is one block)
    local = torch.cat(
        [
            _neighbourhood_means(gap, where, where[start : start + _ROW_BLOCK], k)
            for start in range(0, len(gap), _ROW_BLOCK)
        ]
    )
    return (local - gap.mean(0)).pow(2).sum(-1).mean()


class ContrastiveLoss(nn.Module):
    """The configured InfoNCE; ``log_scale`` is a parameter only when learnable."""

    def __init__(
        self,
        config: LossConfig,
        tactile_features: int | None = None,
        vision_features: int | None = None,
    ) -> None:
        """``tactile_features``, ``vision_features``: the widths of the trunks' pooled features,
        which a ``tactile_self_head`` or ``vision_self_head`` maps from."""
        super().__init__()
        self.symmetric = config.kind == "symmetric"
        self.tactile_self_weight = config.tactile_self_weight
        self.vision_self_weight = config.vision_self_weight
        # the tactile head keeps its first name: its state-file keys are what they always were
        self.self_head: nn.Sequential | None = None
        self.vision_self_head: nn.Sequential | None = None
        for modality, features in (("tactile", tactile_features), ("vision", vision_features)):
            width = config.self_head(modality)
            if not width:
                continue
            if features is None:
                raise ValueError(
                    f"a {modality}_self_head needs the {modality} trunk's feature width"
                )
            head = _projection(features, width)
            if modality == "tactile":
                self.self_head = head
            else:
                self.vision_self_head = head
        self.paste_margin = config.paste_margin
        self.paste_tactile_weight = config.paste_tactile_weight
        self.paste_tactile_ceiling = config.paste_tactile_ceiling
        self.gap_weight = config.gap_weight
        self.local_gap_weight = config.local_gap_weight
        self.local_gap_neighbours = config.local_gap_neighbours
        self.dense_weight = config.dense_weight
        self.dense_cells = config.dense_cells
        self.dense_scale = 1.0 / config.dense_temperature
        self.dense_heads: nn.ModuleDict | None = None
        if config.dense_weight > 0:
            if tactile_features is None or vision_features is None:
                raise ValueError("a dense term needs both trunks' feature widths")
            self.dense_heads = nn.ModuleDict(
                {
                    "vision": _dense_projection(vision_features, config.dense_head),
                    "tactile": _dense_projection(tactile_features, config.dense_head),
                }
            )
        self.max_log_scale = math.log(config.max_scale)
        log_scale = torch.tensor(math.log(1.0 / config.temperature))
        if config.learnable_temperature:
            self.log_scale = nn.Parameter(log_scale)
        else:
            self.register_buffer("log_scale", log_scale)

    def scale(self) -> torch.Tensor:
        # clamped as CLIP does: an unbounded scale lets the loss blow up on a few easy batches
        return self.log_scale.clamp(max=self.max_log_scale).exp()

    def forward(
        self,
        vision: torch.Tensor,
        tactile: torch.Tensor,
        tactile_2: torch.Tensor | None = None,
        features: tuple[torch.Tensor, torch.Tensor] | None = None,
        vision_2: torch.Tensor | None = None,
        vision_features: tuple[torch.Tensor, torch.Tensor] | None = None,
        queued: tuple[tuple[torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor]]
        | None = None,
        dense: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None,
        pasted: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """The cross-modal InfoNCE, plus each modality's self weight times the symmetric one
        between its views and their second views where these are given: ``tactile_2`` and
        ``vision_2``, their embeddings, on the shared embedding; ``features`` (tactile) and
        ``vision_features``, the trunk's pooled features of the first views and of the second,
        with that modality's own head, which projects them first. ``queued``: the momentum
        copies' keys of the batch and the queues, each (vision, tactile), for MoCo's term in
        place of the batch's live one. ``dense``: the vision and tactile trunk maps and the
        pairs' correspondence, for the dense term (when its weight is set). ``pasted``: (P, 2)
        rows of the batch, each pasted pair's and its recipient's, for ``paste_margin`` and
        ``paste_tactile_weight`` (that weight times :func:`pasted_tactile_hinge`). With
        ``gap_weight``, that weight times :func:`squared_modality_gap` of the batch; with
        ``local_gap_weight``, that weight times :func:`local_gap_spread`."""
        scale = self.scale()
        hard = None if pasted is None else (pasted, self.paste_margin)
        if queued is None:
            loss = info_nce(vision, tactile, scale, self.symmetric, hard)
        else:
            keys, queues = queued
            loss = queued_info_nce((vision, tactile), keys, queues, scale, self.symmetric, hard)
        if self.paste_tactile_weight > 0 and pasted is not None:
            hinge = pasted_tactile_hinge(tactile, pasted, self.paste_tactile_ceiling)
            loss = loss + self.paste_tactile_weight * hinge
        if self.gap_weight > 0:
            loss = loss + self.gap_weight * squared_modality_gap(vision, tactile)
        if self.local_gap_weight > 0:
            spread = local_gap_spread(vision, tactile, self.local_gap_neighbours)
            loss = loss + self.local_gap_weight * spread
        terms = (
            (self.tactile_self_weight, self.self_head, tactile, tactile_2, features),
            (self.vision_self_weight, self.vision_self_head, vision, vision_2, vision_features),
        )
        for weight, head, first_views, second_views, pooled in terms:
            if weight == 0:
                continue
            if head is None:
                if second_views is not None:
                    loss = loss + weight * info_nce(first_views, second_views, scale, True)
            elif pooled is not None:
                first, second = (F.normalize(head(f.float()), dim=-1) for f in pooled)
                loss = loss + weight * info_nce(first, second, scale, True)
        if self.dense_heads is not None and dense is not None:
            vision_map, tactile_map, correspondence = dense
            loss = loss + self.dense_weight * dense_info_nce(
                self.dense_heads["vision"](vision_map.float()),
                self.dense_heads["tactile"](tactile_map.float()),
                correspondence,
                self.dense_cells,
                self.dense_scale,
            )
        return loss
