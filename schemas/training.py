"""Training configuration, the checkpoint manifest, and the rotation-bin convention.

The bin convention lives here (not in ``training``) because ``dataset`` makes the rotation labels
and may import only ``schemas``: both sides must turn an angle into the same bin.

Defaults and where they come from (paper = the SSVTP paper and its appendix, code = the authors'
original code, see REFERENCE.md):

- d = 8 (paper's grid search), RegNetY-800MF (paper and code), 128 x 128 inputs (code).
- Adam with its default lr 1e-3 and no weight decay (paper: "Adam with default parameters"; the
  code used lr 6e-5 with weight decay 1e-5 because it fine-tuned ImageNet weights; here the
  networks start from scratch unless ``pretrained = "imagenet"``, as in
  ``ops/quality/paper_gpu.toml``, which takes the code's values), exponential decay
  gamma = 0.95 per epoch (paper; the code had 0.995), gradient clipping 0.5, batch 512 (paper).
- Loss: symmetric InfoNCE with a learnable logit scale from 1/0.07, see :class:`LossConfig`.
- Rotation network: N_b = 18 bins (paper; the code had 9), batch 32 (paper).
"""

from __future__ import annotations

import math
from typing import Any, Literal

from pydantic import AliasChoices, BaseModel, ConfigDict, Field, field_validator, model_validator

BackboneName = Literal[
    "regnet_y_800mf", "regnet_y_400mf", "regnet_y_1_6gf", "resnet18", "resnet10_narrow", "tiny"
]
MANIFEST_FORMAT = "ssvtp-checkpoint/1"


# --- rotation bins: shared by the dataset (labels) and the rotation network (inference) ------


def bin_width(n_bins: int) -> float:
    return 2.0 * math.pi / n_bins


def angle_to_bin(angle_rad: float, n_bins: int) -> int:
    """The bin of a relative rotation. Bin k is centred on k * 2pi / n_bins, so no rotation is
    the middle of bin 0 (not its edge, where noise would flip it between bins 0 and n-1).

    The angle is the rotation applied to the tactile image relative to the vision image,
    counter-clockwise positive as ``torchvision.transforms.functional.rotate`` (degrees there,
    radians here).
    """
    return math.floor(angle_rad / bin_width(n_bins) + 0.5) % n_bins


def bin_center(index: int, n_bins: int) -> float:
    """Centre angle of bin ``index`` in radians, in [0, 2pi)."""
    return (index % n_bins) * bin_width(n_bins)


# --- configuration ---------------------------------------------------------------------------

PRETRAINED_HELP = (
    "the backbone's starting weights: 'imagenet' (torchvision's ImageNet weights, from the torch "
    "cache, TORCH_HOME, downloaded once if absent), a path to a local weights file "
    "(.safetensors, or a torch .pth loaded with weights_only=True), or 'random'; none: random "
    "with a notice (the paper started from ImageNet)"
)


class EncoderConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    backbone: BackboneName = Field("regnet_y_800mf", description="torchvision backbone or 'tiny'")
    embed_dim: int = Field(8, ge=2, le=1024, description="latent size d (paper: 8)")
    input_size: int = Field(128, ge=16, le=512, description="square input side in pixels")
    pretrained: str | None = Field(
        None,
        # ``pretrained_weights`` (a path) is this setting's earlier name: still read
        validation_alias=AliasChoices("pretrained", "pretrained_weights"),
        description=PRETRAINED_HELP,
    )
    tactile_input: Literal["contact", "frame"] = Field(
        "contact",
        description="what the tactile networks see: 'contact', the contact image 128 + gain x "
        "(frame minus the round's no-contact frame), or 'frame', the raw frame (the authors' "
        "code). Recorded in the checkpoint, so task runners prepare frames the same way",
    )
    tactile_contact_gain: float | None = Field(
        2.0, gt=0, le=64, description="the contact image's gain (null, as 'frame': the raw frame)"
    )

    @property
    def contact_gain(self) -> float | None:
        """The contact image's gain, or None where the tactile networks see the raw frame."""
        return self.tactile_contact_gain if self.tactile_input == "contact" else None


# The largest vision offset that never shows a border: the 32 mm camera patch's half-width less
# the half-diagonal of the 16 mm view turned any way (16 - 8 sqrt 2 = 4.69 mm).
MAX_VISION_OFFSET_MM = 4.6
MAX_BLUR_SIGMA_MM = 2.0  # an eighth of the 16 mm field: a corner's L still shows under it


class AugmentationConfig(BaseModel):
    """What the contrastive pairs' augmentations vary beyond the paper's (appendix) set."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    vision_offset_mm: float | None = Field(
        None,
        ge=0.0,
        le=MAX_VISION_OFFSET_MM,
        description="move each contrastive pair's vision view off the contact centre, "
        "uniformly within a disc of this radius (mm), so the encoders cannot match a pair by "
        "where in the view a thread, edge or seam lies and must match it by what lies there "
        "(a knot on it, a corner); null: the paper's small shift (0.32 mm). Rotation pairs are "
        "never offset",
    )
    blur_share: float = Field(
        0.0,
        ge=0.0,
        le=1.0,
        description="blur each contrastive pair's vision and tactile view, each independently "
        "with this probability, by a Gaussian of sigma drawn from blur_sigma_mm: a pair with one "
        "view blurred past its weave (terry loops 1.2-1.8 mm) can only be matched by its shape, "
        "so the embeddings must carry edges and corners, not texture alone; the rotation "
        "network's pairs and evaluation views are never blurred. 0: no blur (the paper's set)",
    )
    blur_sigma_mm: tuple[float, float] = Field(
        (0.25, 1.0),
        strict=False,
        description="with blur_share: the range sigma (mm) is drawn from uniformly",
    )
    tactile_self_crop: tuple[float, float] = Field(
        (0.5, 0.8),
        strict=False,  # TOML and JSON give a list
        description="with [training.loss] tactile_self_weight: the side of the second tactile "
        "view, a square crop of the first's field turned, shifted and flipped anew, drawn "
        "uniformly from this range of fractions of the field, at two thirds of the input side "
        "(about the first view's scale): matching a part of a contact to the whole needs what "
        "lies there (a knot's ring on its thread), not where in the view it lies",
    )

    vision_self_crop: tuple[float, float] = Field(
        (0.5, 0.8),
        strict=False,
        description="with [training.loss] vision_self_weight: the side of the second vision "
        "view, a square crop of the camera patch's central 16 mm field (the first view's, less "
        "any vision offset) turned, shifted and flipped anew, as tactile_self_crop draws it "
        "for the gel",
    )

    @field_validator("blur_sigma_mm")
    @classmethod
    def _sigma_range(cls, value: tuple[float, float]) -> tuple[float, float]:
        return _ordered_range(value, floor=0.0, ceiling=MAX_BLUR_SIGMA_MM, floor_open=True)

    @field_validator("tactile_self_crop", "vision_self_crop")
    @classmethod
    def _crop_range(cls, value: tuple[float, float]) -> tuple[float, float]:
        return _ordered_range(value, floor=0.1, ceiling=1.0)


def _ordered_range(
    value: tuple[float, float], *, floor: float, ceiling: float, floor_open: bool = False
) -> tuple[float, float]:
    """``value`` if it is [low, high] with floor <= low <= high <= ceiling (floor < low if open)."""
    low, high = value
    above_floor = floor < low if floor_open else floor <= low
    if not (above_floor and low <= high <= ceiling):
        bound = "<" if floor_open else "<="
        raise ValueError(
            f"must be [low, high] with {floor:g} {bound} low <= high <= {ceiling:g}, "
            f"not {list(value)}"
        )
    return value


class LossConfig(BaseModel):
    """InfoNCE over the B x B similarity matrix of a batch.

    ``symmetric`` (default, as the authors' code): (CE(logits) + CE(logits^T)) / 2, so the
    vision->tactile and tactile->vision retrievals the tasks use are both trained.
    ``one_sided``: CE(V T^T) against the diagonal, as the paper writes it.
    logits = scale * V T^T with scale = 1 / temperature. Default: a learnable log(scale) as in
    CLIP, from temperature 0.07, clamped to ``max_scale``. Measured on a 4500-pair sim dataset
    (tiny backbone, 96 px, 15 epochs, BENCHMARKS.md "Training quality"): held-out top-1 / top-5
    retrieval 4.4 % / 17 % against 2.2 % / 11 % with the authors' code's fixed scale e, whose
    bound keeps the training loss far from its floor with d = 8 (no pair can score more than e
    above another). ``learnable_temperature = false`` with ``temperature = 1/e`` is the code's
    choice; the paper's formula literally has scale 1.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    kind: Literal["symmetric", "one_sided"] = "symmetric"
    temperature: float = Field(0.07, gt=0.001, le=100.0, description="initial, if learnable")
    learnable_temperature: bool = True
    max_scale: float = Field(100.0, gt=1.0, description="clamp of a learnable logit scale")
    tactile_self_weight: float = Field(
        0.0,
        ge=0.0,
        le=10.0,
        description="weight of a within-modality term beside the cross-modal one: symmetric "
        "InfoNCE between each tactile view and a second view of the same contact (a smaller "
        "crop, [training.augment] tactile_self_crop), so the tactile encoder tells the batch's "
        "contacts apart by what the gel shows even where the camera does not make it needed; "
        "0: the cross-modal loss alone. Costs a second tactile view a sample (training only)",
    )
    tactile_self_head: int = Field(
        0,
        ge=0,
        le=2048,
        description="with tactile_self_weight: 0 puts the within-modality term on the shared "
        "embedding; n > 0 on a projection head of its own (linear, ReLU, linear to n) from the "
        "tactile trunk's pooled features, as SimCLR and SLIP do, so the trunk is asked to keep "
        "what tells two contacts apart while the cross-modal embedding keeps its dimensions; "
        "the head is trained and resumed, never published",
    )

    vision_self_weight: float = Field(
        0.0,
        ge=0.0,
        le=10.0,
        description="the camera's mirror of tactile_self_weight: symmetric InfoNCE between each "
        "vision view and a second view of its camera patch ([training.augment] "
        "vision_self_crop), so the camera encoder is asked to tell the batch's patches apart by "
        "their shape (a towel's corner against its edge) even where the gel does not make it "
        "needed; 0: none. Costs a second vision view a sample (training only)",
    )
    vision_self_head: int = Field(
        0,
        ge=0,
        le=2048,
        description="with vision_self_weight: 0 puts the camera's term on the shared embedding; "
        "n > 0 on a projection head of its own from the vision trunk's pooled features, as "
        "tactile_self_head does for the gel",
    )

    queue_size: int = Field(
        0,
        ge=0,
        le=65536,
        description="MoCo's queue: n > 0 scores each query also against the other modality's "
        "last n keys, made by momentum copies of the encoders (training.momentum), so the loss "
        "sees n + B negatives instead of the batch's B (Touch and Go held 16 384); the positive "
        "is the momentum copy's key of the pair. 0: the batch's live embeddings alone",
    )
    queue_momentum: float = Field(
        0.99,
        ge=0.0,
        lt=1.0,
        description="with queue_size: how much of its weights each momentum copy keeps a step "
        "(MoCo's m; 0.99 follows an encoder over about 100 steps, a run here has 400-1200)",
    )

    dense_weight: float = Field(
        0.0,
        ge=0.0,
        le=10.0,
        description="weight of a local cross-modal term beside the global one: symmetric "
        "InfoNCE between cells of the tactile trunk's feature map and the vision trunk's "
        "features at the same physical points (each pair's drawn geometry says where), among "
        "every drawn cell of the batch, its own image's included, so that a cell on a knot "
        "must be told from one on its thread where the global embedding needs only the thread; "
        "0: none. Projection heads of its own (1 x 1 convolutions, as DenseCL), never published; "
        "one process only (refused under torchrun)",
    )
    dense_head: int = Field(
        32, ge=2, le=1024, description="with dense_weight: the dense projection's width"
    )
    dense_cells: int = Field(
        8,
        ge=1,
        le=256,
        description="with dense_weight: tactile cells drawn a pair, among those on the gel that "
        "the vision view also shows (B x cells candidates for each)",
    )
    dense_temperature: float = Field(
        0.2, gt=0.001, le=10.0, description="with dense_weight: its fixed temperature (DenseCL's)"
    )

    paste_share: float = Field(
        0.0,
        ge=0.0,
        le=1.0,
        description="pasted pairs (dataset.paste): this share of each batch's pairs is copied "
        "with a disc of another pair of the batch pasted into both views at the same physical "
        "points, and joins the batch as pairs of their own: each is the hard negative of the "
        "pair it was made from, from which it differs by the disc alone, so the global embedding "
        "must keep what a few millimetres of the contact show (a knot on its thread). 0: none. "
        "Costs that share more of each step; not with the self terms (a pasted pair has no "
        "second view)",
    )
    paste_radius_mm: float = Field(
        2.0, gt=0.0, le=5.0, description="with paste_share: the pasted disc's radius (mm)"
    )
    paste_from: Literal["random", "salient"] = Field(
        "random",
        description="with paste_share: where the disc lies, at random or where the donor's "
        "tactile view deviates most from its own blur (a knot, a button, a seam's crossing), "
        "found from the image alone",
    )
    paste_content: Literal["patch", "relief"] = Field(
        "patch",
        description="with paste_share: what the disc carries, the donor's pixels ('patch': its "
        "weave and thread come along) or only its relief between 0.5 mm and the radius added "
        "to the recipient's own pixels ('relief': a knot's ring on the recipient's weave)",
    )
    paste_donors: Literal["random", "strongest"] = Field(
        "random",
        description="with paste_share and paste_from = 'salient': whose discs are pasted, any "
        "other pair's or one of the quarter of the batch whose salient discs show the most "
        "('strongest': a seam's crossing, a button, a knot rather than plain weave)",
    )
    paste_margin: float = Field(
        0.0,
        ge=0.0,
        le=1.0,
        description="with paste_share: a cosine margin on each pasted pair's own hard negatives "
        "(CosFace's additive margin, on those logits only): the pasted pair's vision against "
        "its recipient's tactile view and the recipient's vision against the pasted tactile "
        "view, both ways, score this much higher in the loss, so a pasted pair must sit that "
        "far from the pair it was made from, not merely below it (the learned scale is content "
        "with a knot at 0.96 of its thread). 0: the plain InfoNCE. One process only",
    )
    paste_tactile_weight: float = Field(
        0.0,
        ge=0.0,
        le=100.0,
        description="with paste_share: this weight times the mean, over the batch's pasted "
        "pairs, of how far each pasted tactile view's cosine similarity to its recipient's "
        "tactile view rises above paste_tactile_ceiling (a hinge), added to the loss. The "
        "anomaly detector compares touch with touch, which paste_margin, across the "
        "modalities, reaches only through the camera. 0: no such term. One process only",
    )
    paste_tactile_ceiling: float = Field(
        0.0,
        ge=-1.0,
        le=1.0,
        description="with paste_tactile_weight: the cosine similarity between a pasted "
        "tactile view and its recipient's above which the term acts (the detector's m1 is 0.3)",
    )

    gap_weight: float = Field(
        0.0,
        ge=0.0,
        le=100.0,
        description="this weight times the squared distance between the batch's mean vision "
        "embedding and its mean tactile embedding, added to the loss: InfoNCE does not see an "
        "offset between the two clouds (the modality gap), the tasks' cross-modal comparisons "
        "do. Measured at 10 in BENCHMARKS.md: it shrinks the training pairs' gap by a fifth and "
        "lowers Table IV. 0: off",
    )
    local_gap_weight: float = Field(
        0.0,
        ge=0.0,
        le=100.0,
        description="this weight times the mean squared distance between each pair's local "
        "modality gap (the mean of vision minus tactile over it and its nearest neighbours in "
        "the batch, by the two embeddings' detached sum) and the batch's gap, added to the "
        "loss: InfoNCE leaves one kind's common offset between its two clouds almost free, and "
        "a towel's tactile points shifted along the camera's corner-edge axis lose Table IV a "
        "class. The batch's own gap is left alone (gap_weight pulls on that). 0: off",
    )
    local_gap_neighbours: int = Field(
        8,
        ge=2,
        le=256,
        description="with local_gap_weight: how many pairs of the batch, the pair itself "
        "among them, make its local gap",
    )

    @model_validator(mode="after")
    def _strongest_donors_are_salient(self) -> LossConfig:
        if self.paste_donors == "strongest" and self.paste_from != "salient":
            raise ValueError(
                "paste_donors = 'strongest' ranks the donors by their salient discs: it needs "
                "paste_from = 'salient'"
            )
        return self

    @model_validator(mode="after")
    def _pasted_terms_need_pasted_pairs(self) -> LossConfig:
        acts_on = {"paste_margin": "hard negatives", "paste_tactile_weight": "tactile views"}
        for option, what in acts_on.items():
            if getattr(self, option) > 0 and self.paste_share == 0:
                raise ValueError(f"{option} acts on the pasted pairs' {what}: set paste_share too")
        return self

    @model_validator(mode="after")
    def _paste_has_no_second_views(self) -> LossConfig:
        if self.paste_share > 0 and (self.tactile_self_weight > 0 or self.vision_self_weight > 0):
            raise ValueError(
                "paste_share cannot be combined with tactile_self_weight or vision_self_weight: "
                "a pasted pair has no second view for the self terms"
            )
        return self

    @property
    def needs_correspondence(self) -> bool:
        """Whether the batches must carry each pair's geometry (the dense term, pasted pairs)."""
        return self.dense_weight > 0 or self.paste_share > 0

    @model_validator(mode="after")
    def _self_head_needs_the_term(self) -> LossConfig:
        for modality in ("tactile", "vision"):
            if self.self_head(modality) and not self.self_weight(modality):
                raise ValueError(
                    f"{modality}_self_head needs {modality}_self_weight > 0 (the term it serves)"
                )
        return self

    def self_weight(self, modality: str) -> float:
        """The within-modality term's weight for ``vision`` or ``tactile``."""
        return float(getattr(self, f"{modality}_self_weight"))

    def self_head(self, modality: str) -> int:
        """The width of that term's own projection head; 0: on the shared embedding."""
        return int(getattr(self, f"{modality}_self_head"))


class OptimConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    lr: float = Field(1e-3, gt=0, le=1.0)
    weight_decay: float = Field(0.0, ge=0)
    lr_gamma: float = Field(0.95, gt=0, le=1.0, description="exponential decay per epoch")
    grad_clip: float = Field(0.5, gt=0, description="max global gradient norm")
    batch_size: int = Field(512, ge=2, description="global batch, split over DDP ranks")
    epochs: int = Field(100, ge=0)
    same_round_share: float = Field(
        0.0,
        ge=0.0,
        le=1.0,
        description="share of each batch drawn from one collection round (hard negatives: "
        "pairs of one surface, its cloth, threads and towels, told apart by what differs), the "
        "rest from the seeded permutation; 0: every batch from the permutation alone",
    )
    same_round_neighbours: int = Field(
        0,
        ge=0,
        le=256,
        description="with same_round_share: make the round's share of clusters of this many "
        "spatial neighbours (nearest by the collector's tactile poses), so that a knot's pair "
        "meets its own thread's and a corner its towel's edges; 0: the round's pairs at random",
    )


class RotationOptimConfig(OptimConfig):
    """The rotation network's optimiser: the paper's batch of 32. A class of its own so that a
    partial ``[training.rotation.optim]`` table keeps this default instead of the encoders' 512."""

    batch_size: int = Field(32, ge=2, description="global batch, split over DDP ranks")


RotationKind = Literal["turn_scan", "stacked"]
RotationPeriod = Literal[360, 180]


class RotationConfig(BaseModel):
    """The rotation network. ``turn_scan`` (default) scores each of the N_b turns of the tactile
    view by how well its feature map matches the vision view's (one orientation-sensitive
    encoder pair, scanned over the turns); ``stacked`` is the authors' code: one backbone on the
    two images stacked into 6 channels, an MLP to N_b logits. Measured on 20000 sim pairs, from
    scratch (BENCHMARKS.md "Training quality"): ``stacked`` stays at chance where ``turn_scan``
    learns within a few hundred steps."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    enabled: bool = True
    kind: RotationKind = "turn_scan"
    backbone: BackboneName = "regnet_y_800mf"
    bins: int = Field(18, ge=2, le=360, description="N_b (paper: 18, code: 9)")
    period_deg: RotationPeriod = Field(
        360,
        description="360: the relative rotation over the full turn (the paper's); 180: labels "
        "modulo 180 degrees, trained on the distribution folded onto the half circle (bin k "
        "and k + N_b/2 count together), for two-fold symmetric features whose sense edge "
        "following takes from its previous heading; needs an even N_b",
    )
    hidden: int = Field(256, ge=8, description="stacked: width of the MLP head")
    map_channels: int = Field(
        16, ge=1, le=256, description="turn_scan: channels of the compared feature maps"
    )
    pretrained: str | None = Field(
        None,
        validation_alias=AliasChoices("pretrained", "pretrained_weights"),
        description=PRETRAINED_HELP,
    )
    optim: RotationOptimConfig = Field(default_factory=RotationOptimConfig)

    def publishes_network(self, from_parent: bool) -> bool:
        """Whether a run publishes a rotation network: one it trains, or its parent's kept as
        it was; never the random start of a run with no epochs (the tasks would read it as
        trained)."""
        return self.enabled and (self.optim.epochs > 0 or from_parent)

    def reads_start_weights(self, from_parent: bool) -> bool:
        """Whether a run reads the network's configured start (``pretrained``): only one that
        trains it from no parent's weights."""
        return self.enabled and self.optim.epochs > 0 and not from_parent

    @model_validator(mode="after")
    def _half_turn_needs_even_bins(self) -> RotationConfig:
        if self.period_deg == 180 and self.bins % 2:
            raise ValueError(
                f"rotation period_deg = 180 needs an even number of bins (a bin and its "
                f"opposite fold together), got bins = {self.bins}"
            )
        return self


class ValidationConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    candidates: int = Field(100, ge=2, description="retrieval among this many held-out pairs")
    draws: int = Field(
        50, ge=1, description="groups of candidates drawn at random (seeded) and averaged"
    )
    seed: int = Field(0, ge=0, description="the draws' seed: the same pairs for every checkpoint")
    every_epochs: int = Field(1, ge=1)


class RunConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    seed: int = Field(0, ge=0)
    state_every_steps: int = Field(
        50, ge=1, description="write the resumable training state this often (and every epoch)"
    )
    num_workers: int = Field(0, ge=0, description="DataLoader worker processes per rank")
    amp: bool = Field(True, description="mixed precision; only ever used on CUDA")
    progress: bool = Field(True, description="tqdm progress bars (rank 0)")
    log_every_steps: int = Field(10, ge=1)
    threads: int = Field(
        0, ge=0, description="torch intra-op threads per process; 0 keeps torch's default"
    )


class TrainingConfig(BaseModel):
    """The ``[training]`` section: everything one training run needs besides its data."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    encoder: EncoderConfig = Field(default_factory=EncoderConfig)
    augment: AugmentationConfig = Field(default_factory=AugmentationConfig)
    loss: LossConfig = Field(default_factory=LossConfig)
    optim: OptimConfig = Field(default_factory=OptimConfig)
    rotation: RotationConfig = Field(default_factory=RotationConfig)
    validation: ValidationConfig = Field(default_factory=ValidationConfig)
    run: RunConfig = Field(default_factory=RunConfig)


def run_identity(dumped: dict[str, Any]) -> dict[str, Any]:
    """What names a run and must match on its resume, from its dumped configuration (a
    config's ``model_dump(mode="json")``, or a run directory's saved one): the whole
    configuration but how it shows progress (a run started at a terminal resumes under nohup
    with ``--no-progress``)."""
    run = {k: v for k, v in dumped.get("run", {}).items() if k != "progress"}
    return {**dumped, "run": run}


# --- checkpoint manifest ---------------------------------------------------------------------

FILE_NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,100}\.safetensors$"
VERSION_PATTERN = r"^v[0-9]{4,}$"
SHA256_PATTERN = r"^[0-9a-f]{64}$"


class FileEntry(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    sha256: str = Field(pattern=SHA256_PATTERN)
    size: int = Field(ge=0, description="bytes")


class Initialisation(BaseModel):
    """Where a published network's weights started from."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    source: Literal["random", "imagenet", "file", "parent"]
    name: str | None = Field(
        None,
        description="torchvision's weights (e.g. RegNet_Y_800MF_Weights.IMAGENET1K_V2), "
        "or the parent version",
    )
    file: str | None = Field(None, description="the weights file (in the torch cache, or a path)")
    sha256: str | None = Field(None, pattern=SHA256_PATTERN, description="of that file")


class ShardRef(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    path: str
    sha256: str = Field(pattern=SHA256_PATTERN)


class DatasetLineage(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    version: str | None = Field(None, description="the dataset version id (a content hash)")
    shards: list[ShardRef] = Field(default_factory=list, description="every shard trained on")
    samples: int | None = Field(None, ge=0)
    note: str | None = Field(None, description="e.g. 'synthetic' for test data")


class ModelSpec(BaseModel):
    """Enough to rebuild every network before loading its weights."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    backbone: BackboneName
    embed_dim: int = Field(ge=2, le=1024)
    input_size: int = Field(ge=16, le=512)
    rotation_backbone: BackboneName | None = None
    rotation_bins: int | None = Field(None, ge=2, le=360)
    rotation_hidden: int | None = Field(None, ge=8)
    rotation_kind: RotationKind = Field(
        "stacked", description="which rotation network (checkpoints before turn_scan: stacked)"
    )
    rotation_map_channels: int | None = Field(None, ge=1, le=256)
    rotation_period_deg: RotationPeriod = Field(
        360, description="180: the rotation network was trained modulo a half turn"
    )
    tactile_contact_gain: float | None = Field(
        None, description="set: tactile inputs are contact images with this gain (see encoder)"
    )

    @model_validator(mode="after")
    def _rotation_fields_need_its_backbone(self) -> ModelSpec:
        rotation_fields = self.rotation_bins or self.rotation_hidden or self.rotation_map_channels
        if self.rotation_backbone is None and rotation_fields:
            raise ValueError(
                "rotation_bins, rotation_hidden and rotation_map_channels need a rotation_backbone"
            )
        return self


class CheckpointDraft(BaseModel):
    """What a trainer hands to the registry; the registry adds the version and the date."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    format: Literal["ssvtp-checkpoint/1"] = "ssvtp-checkpoint/1"
    run_id: str = Field(
        min_length=1, max_length=100, description="one training run; publishing it twice is a no-op"
    )
    parent_version: str | None = Field(None, pattern=VERSION_PATTERN)
    dataset: DatasetLineage = Field(default_factory=DatasetLineage)
    model: ModelSpec
    training_config: dict[str, Any] = Field(default_factory=dict)
    metrics: dict[str, float] = Field(default_factory=dict)
    code_version: str = "unknown"
    initialisation: dict[str, Initialisation] = Field(
        default_factory=dict,
        description="network name -> where its weights started (absent before this was kept)",
    )
    networks: dict[str, str] = Field(description="network name -> its file, e.g. vision")
    files: dict[str, FileEntry] = Field(description="file name -> sha256 and size")


class CheckpointManifest(CheckpointDraft):
    version: str = Field(pattern=VERSION_PATTERN)
    created: str = Field(description="UTC, ISO 8601")


class VersionSummary(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    version: str
    created: str
    parent_version: str | None
    dataset_version: str | None
    backbone: str
    metrics: dict[str, float]
    bytes: int


class RegistryListing(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    latest: str | None
    versions: list[VersionSummary]
