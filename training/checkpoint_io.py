"""Tensor files without pickles, written atomically; the resumable training state.

Every network and every optimiser tensor is stored as safetensors: a length-prefixed JSON header
and raw little-endian buffers, parsed without running code. :func:`load_tensors` checks the
header before handing the file to the safetensors parser and names what it found instead (a
pickle, a ``torch.save`` zip), so a renamed ``.pth`` is refused with a clear reason.

The training state is two files: ``state-<step>.safetensors`` (model, optimiser and RNG tensors)
and ``state.json`` (everything else, plus the sha256 of the tensor file). ``state.json`` is the
commit point: it is replaced with ``os.replace`` only after its tensor file is complete and
fsynced, so a kill at any instant leaves the previous state or the new one, never a mix.
"""

from __future__ import annotations

import hashlib
import json
import struct
from collections.abc import Mapping
from pathlib import Path
from typing import Any, BinaryIO

import safetensors.torch
import torch

from schemas.errors import SsvtpError
from schemas.files import atomic_write_bytes

MAX_HEADER_BYTES = 100 * 1024 * 1024  # the safetensors library's own bound
STATE_JSON = "state.json"
CHUNK = 1 << 20


class CheckpointFormatError(SsvtpError):
    """A file is not a well-formed safetensors file (and is never unpickled to find out)."""


class TrainingStateError(SsvtpError):
    """The saved training state is unreadable or does not match this run."""


# --- hashing and atomic writes ---------------------------------------------------------------


def sha256_stream(stream: BinaryIO) -> tuple[str, int]:
    digest = hashlib.sha256()
    size = 0
    while chunk := stream.read(CHUNK):
        digest.update(chunk)
        size += len(chunk)
    return digest.hexdigest(), size


def sha256_file(path: Path) -> tuple[str, int]:
    with path.open("rb") as stream:
        return sha256_stream(stream)


def atomic_write_json(path: Path, value: Any) -> None:
    atomic_write_bytes(path, (json.dumps(value, indent=2, sort_keys=True) + "\n").encode())


# --- safetensors -----------------------------------------------------------------------------


def save_tensors(
    path: Path, tensors: Mapping[str, torch.Tensor], metadata: Mapping[str, str] | None = None
) -> None:
    """Write ``tensors`` to ``path`` atomically (temp file, fsync, rename)."""
    plain = {name: t.detach().to("cpu").contiguous() for name, t in tensors.items()}
    data = safetensors.torch.save(plain, metadata=dict(metadata) if metadata else None)
    atomic_write_bytes(path, data)


def check_safetensors_header(path: Path, label: str | None = None) -> dict[str, Any]:
    """The parsed header of a safetensors file; refuses anything else, saying what it is.

    ``label`` names the file in messages instead of its path (for answers to HTTP clients)."""
    what = label or str(path)
    try:
        size = path.stat().st_size
        with path.open("rb") as stream:
            head = stream.read(8)
            header_len = struct.unpack("<Q", head)[0] if len(head) == 8 else -1
            fits = 0 <= header_len <= MAX_HEADER_BYTES and 8 + header_len <= size
            # a safetensors file starts with its header's length, whose low byte may be anything
            # (0x80 included): the signatures of other formats count only where it cannot be one
            if not fits and head[:2] == b"PK":
                raise CheckpointFormatError(
                    f"{what} is a torch.save zip archive (pickle inside), not safetensors; "
                    "refusing to load it because unpickling can execute code"
                )
            if not fits and head[:1] == b"\x80":
                raise CheckpointFormatError(
                    f"{what} is a Python pickle, not safetensors; refusing to load it because "
                    "unpickling can execute code"
                )
            if len(head) < 8:
                raise CheckpointFormatError(f"{what} is too short to be a safetensors file")
            if not fits:
                raise CheckpointFormatError(
                    f"{what} is not a safetensors file (header length {header_len} does not fit "
                    f"a file of {size} bytes)"
                )
            raw = stream.read(header_len)
    except OSError as err:
        raise CheckpointFormatError(f"cannot read {what}: {err.strerror or err}") from None
    try:
        header = json.loads(raw)
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise CheckpointFormatError(f"{what} is not a safetensors file (bad header)") from None
    if not isinstance(header, dict):
        raise CheckpointFormatError(f"{what} is not a safetensors file (header is not a map)")
    return header


def load_tensors(path: Path) -> dict[str, torch.Tensor]:
    """Tensors of a safetensors file on the CPU. Never unpickles."""
    check_safetensors_header(path)
    try:
        return safetensors.torch.load_file(str(path), device="cpu")
    except Exception as err:  # the parser raises SafetensorError for truncated or bad buffers
        raise CheckpointFormatError(f"{path} is not a valid safetensors file: {err}") from None


def load_metadata(path: Path) -> dict[str, str]:
    meta = check_safetensors_header(path).get("__metadata__") or {}
    return {str(k): str(v) for k, v in meta.items()}


# --- optimiser state: tensors to safetensors, the rest to JSON --------------------------------


def split_state_dict(
    state: Mapping[str, Any], prefix: str
) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """An optimiser/scheduler/scaler state dict as (tensors by flat name, JSON-able rest).

    Tensors are replaced in the JSON part by ``{"__tensor__": name}``, so :func:`join_state_dict`
    can put them back where they were.
    """
    tensors: dict[str, torch.Tensor] = {}

    def walk(value: Any, path: str) -> Any:
        if isinstance(value, torch.Tensor):
            tensors[path] = value
            return {"__tensor__": path}
        if isinstance(value, Mapping):
            # JSON object keys are strings; remember int keys (optimiser state is keyed by int)
            return {
                "__map__": [[k, walk(v, f"{path}.{k}")] for k, v in value.items()],
            }
        if isinstance(value, list | tuple):
            return [walk(v, f"{path}.{i}") for i, v in enumerate(value)]
        if value is None or isinstance(value, bool | int | float | str):
            return value
        raise TrainingStateError(f"cannot store {type(value).__name__} at {path} in JSON")

    rest = walk(state, prefix)
    return tensors, rest


def join_state_dict(rest: Any, tensors: Mapping[str, torch.Tensor]) -> Any:
    if isinstance(rest, dict) and "__tensor__" in rest:
        name = rest["__tensor__"]
        if name not in tensors:
            raise TrainingStateError(f"the training state lacks the tensor {name}")
        return tensors[name]
    if isinstance(rest, dict) and "__map__" in rest:
        return {k: join_state_dict(v, tensors) for k, v in rest["__map__"]}
    if isinstance(rest, list):
        return [join_state_dict(v, tensors) for v in rest]
    return rest


def save_training_state(
    directory: Path, step: int, tensors: Mapping[str, torch.Tensor], info: Mapping[str, Any]
) -> None:
    """Write one resumable state; older tensor files are removed once the new one is live."""
    directory.mkdir(parents=True, exist_ok=True)
    name = f"state-{step:09d}.safetensors"
    save_tensors(directory / name, tensors)
    digest, size = sha256_file(directory / name)
    atomic_write_json(
        directory / STATE_JSON, {**info, "tensors": name, "sha256": digest, "size": size}
    )
    for old in directory.glob("state-*.safetensors"):
        if old.name != name:
            old.unlink(missing_ok=True)


def load_training_state(directory: Path) -> tuple[dict[str, torch.Tensor], dict[str, Any]] | None:
    """The last committed state, or None when there is none yet."""
    path = directory / STATE_JSON
    if not path.exists():
        return None
    try:
        info = json.loads(path.read_text())
        tensor_path = directory / info["tensors"]
        digest, size = sha256_file(tensor_path)
    except (OSError, ValueError, KeyError) as err:
        raise TrainingStateError(
            f"the training state in {directory} is unreadable: {err}"
        ) from None
    if (digest, size) != (info["sha256"], info["size"]):
        raise TrainingStateError(
            f"the training state {tensor_path} does not match {path} (sha256 or size); "
            "delete the run directory to start over"
        )
    return load_tensors(tensor_path), info
