"""What a checkpoint's files must hold: exactly the tensors its model spec builds.

A version is published, and loaded, only when its manifest names the networks its model spec
calls for (vision and tactile; rotation exactly when the spec has a rotation backbone) and every
network file's safetensors header lists that network's tensors with their shapes and dtypes, in
byte ranges that tile the file. Only headers are read, so a header claiming a 40 GB tensor is
refused without reading anything else.
"""

from __future__ import annotations

import functools
import math
import struct
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from schemas.errors import SsvtpError
from schemas.training import CheckpointDraft, EncoderConfig, ModelSpec, RotationConfig
from training.checkpoint_io import check_safetensors_header
from training.models import Encoder
from training.rotation import build_rotation_net

ENCODERS = ("vision", "tactile")
ROTATION = "rotation"
DEFAULT_ROTATION_BINS = 18
DEFAULT_ROTATION_HIDDEN = 256
DEFAULT_ROTATION_MAP_CHANNELS = 16
# safetensors' dtype names and item sizes
_DTYPES: dict[torch.dtype, tuple[str, int]] = {
    torch.float64: ("F64", 8),
    torch.float32: ("F32", 4),
    torch.float16: ("F16", 2),
    torch.bfloat16: ("BF16", 2),
    torch.int64: ("I64", 8),
    torch.int32: ("I32", 4),
    torch.int16: ("I16", 2),
    torch.int8: ("I8", 1),
    torch.uint8: ("U8", 1),
    torch.bool: ("BOOL", 1),
}

TensorSpec = tuple[str, tuple[int, ...]]  # (safetensors dtype, shape)


class CheckpointSpecError(SsvtpError):
    """A checkpoint's manifest or files do not match its model spec; the message says how."""


def build_network(spec: ModelSpec, network: str) -> torch.nn.Module:
    """The (untrained) network ``network`` as ``spec`` describes it."""
    if network in ENCODERS:
        config = EncoderConfig(
            backbone=spec.backbone, embed_dim=spec.embed_dim, input_size=spec.input_size
        )
        return Encoder(config, network, init_weights=False)
    if network == ROTATION and spec.rotation_backbone is not None:
        rotation = RotationConfig(
            kind=spec.rotation_kind,
            backbone=spec.rotation_backbone,
            bins=spec.rotation_bins or DEFAULT_ROTATION_BINS,
            hidden=spec.rotation_hidden or DEFAULT_ROTATION_HIDDEN,
            map_channels=spec.rotation_map_channels or DEFAULT_ROTATION_MAP_CHANNELS,
        )
        return build_rotation_net(rotation, init_weights=False)
    raise CheckpointSpecError(f"the model spec has no network {network!r}")


@functools.lru_cache(maxsize=32)
def expected_tensors(spec: ModelSpec, network: str) -> dict[str, TensorSpec]:
    state = build_network(spec, network).state_dict()
    return {name: (_DTYPES[t.dtype][0], tuple(t.shape)) for name, t in state.items()}


def check_networks(manifest: CheckpointDraft, label: str) -> None:
    """The manifest names the networks its spec calls for, and only their files."""
    networks = manifest.networks
    wanted = {*ENCODERS, *([ROTATION] if manifest.model.rotation_backbone is not None else [])}
    if set(networks) != wanted:
        raise CheckpointSpecError(
            f"{label}: the model spec calls for the networks {sorted(wanted)}, the manifest "
            f"lists {sorted(networks)}"
        )
    unused = sorted(set(manifest.files) - set(networks.values()))
    if unused:
        raise CheckpointSpecError(f"{label}: {unused[0]} is no network's file")


def check_network_files(directory: Path, manifest: CheckpointDraft, label: str) -> None:
    """Every network file in ``directory`` holds what ``manifest.model`` builds; else raise."""
    check_networks(manifest, label)
    for network, file_name in sorted(manifest.networks.items()):
        where = f"{label}: {file_name}"
        header = check_safetensors_header(directory / file_name, label=where)
        expected = expected_tensors(manifest.model, network)
        _check_header(header, expected, directory / file_name, f"{where} ({network} network)")


def _check_header(
    header: Mapping[str, Any], expected: Mapping[str, TensorSpec], path: Path, where: str
) -> None:
    tensors = {name: entry for name, entry in header.items() if name != "__metadata__"}
    missing = sorted(set(expected) - set(tensors))
    if missing:
        raise CheckpointSpecError(f"{where} lacks {missing[0]}, which its model spec builds")
    extra = sorted(set(tensors) - set(expected))
    if extra:
        raise CheckpointSpecError(f"{where} has {extra[0]}, which its model spec does not build")
    spans: list[tuple[int, int]] = []
    for name, (dtype, shape) in expected.items():
        entry = tensors[name]
        if not isinstance(entry, dict) or entry.get("dtype") != dtype:
            raise CheckpointSpecError(f"{where}: {name} is not {dtype}")
        if list(entry.get("shape", ())) != list(shape):
            raise CheckpointSpecError(
                f"{where}: {name} has shape {entry.get('shape')}, the model spec builds "
                f"{list(shape)}"
            )
        offsets = entry.get("data_offsets")
        size = math.prod(shape) * _itemsize(dtype)
        if (
            not isinstance(offsets, list)
            or len(offsets) != 2
            or not all(isinstance(v, int) for v in offsets)
            or offsets[1] - offsets[0] != size
        ):
            raise CheckpointSpecError(f"{where}: {name} does not span its {size} bytes")
        spans.append((offsets[0], offsets[1]))
    with path.open("rb") as stream:
        (header_len,) = struct.unpack("<Q", stream.read(8))
    data_len = path.stat().st_size - 8 - header_len
    position = 0
    for start, end in sorted(spans):
        if start != position:
            raise CheckpointSpecError(f"{where}: its tensors overlap or leave gaps")
        position = end
    if position != data_len:
        raise CheckpointSpecError(
            f"{where}: the header claims {position} bytes of tensors, the file holds {data_len}"
        )


def _itemsize(dtype: str) -> int:
    return next(size for name, size in _DTYPES.values() if name == dtype)
