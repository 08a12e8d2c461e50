"""safetensors only: round trips, pickles refused without being run, the training state."""

from __future__ import annotations

import os
import pickle
from pathlib import Path

import pytest
import torch

from training.checkpoint_io import (
    CheckpointFormatError,
    TrainingStateError,
    join_state_dict,
    load_tensors,
    load_training_state,
    save_tensors,
    save_training_state,
    split_state_dict,
)


class Exploit:
    """Unpickling this creates a marker file: proof that code ran."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[object, tuple[str, str]]:
        return (os.makedirs, (str(self.marker), "0o777"))


def test_round_trip(tmp_path: Path) -> None:
    tensors = {"a": torch.randn(3, 4), "b": torch.arange(5), "s": torch.tensor(2.5)}
    save_tensors(tmp_path / "x.safetensors", tensors, {"network": "vision"})
    loaded = load_tensors(tmp_path / "x.safetensors")
    assert loaded.keys() == tensors.keys()
    assert all(torch.equal(loaded[k], tensors[k]) for k in tensors)
    assert not list(tmp_path.glob(".*.tmp"))  # the temp file was renamed, not left behind


@pytest.mark.parametrize("kind", ["pickle", "torch.save"])
def test_a_pickle_bearing_file_is_refused_and_never_run(tmp_path: Path, kind: str) -> None:
    marker = tmp_path / "code-ran"
    path = tmp_path / "vision.safetensors"
    if kind == "pickle":
        path.write_bytes(pickle.dumps({"w": Exploit(marker)}))
    else:
        torch.save({"w": Exploit(marker)}, path)
    with pytest.raises(CheckpointFormatError, match="refusing to load it because unpickling"):
        load_tensors(path)
    assert not marker.exists()


@pytest.mark.parametrize(
    "data",
    [b"", b"\x08\x00\x00\x00\x00\x00\x00\x00{}", b"\xff" * 8 + b"{}", b"\x02\0\0\0\0\0\0\0[]"],
)
def test_malformed_files_are_refused(tmp_path: Path, data: bytes) -> None:
    path = tmp_path / "bad.safetensors"
    path.write_bytes(data)
    with pytest.raises(CheckpointFormatError):
        load_tensors(path)


def test_truncated_file_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "x.safetensors"
    save_tensors(path, {"a": torch.randn(100)})
    path.write_bytes(path.read_bytes()[:-10])
    with pytest.raises(CheckpointFormatError):
        load_tensors(path)


def test_optimizer_state_survives_split_and_join() -> None:
    model = torch.nn.Linear(3, 2)
    optimizer = torch.optim.Adam(model.parameters(), lr=0.1)
    model(torch.randn(4, 3)).sum().backward()
    optimizer.step()
    tensors, rest = split_state_dict(optimizer.state_dict(), "optim")
    restored = torch.optim.Adam(torch.nn.Linear(3, 2).parameters(), lr=0.5)
    restored.load_state_dict(join_state_dict(rest, tensors))
    a, b = optimizer.state_dict(), restored.state_dict()
    assert a["param_groups"][0]["lr"] == b["param_groups"][0]["lr"] == 0.1
    assert torch.equal(a["state"][0]["exp_avg"], b["state"][0]["exp_avg"])


def test_training_state_commits_atomically_and_checks_its_tensors(tmp_path: Path) -> None:
    assert load_training_state(tmp_path) is None
    save_training_state(tmp_path, 1, {"w": torch.ones(2)}, {"epoch": 0})
    save_training_state(tmp_path, 2, {"w": torch.full((2,), 2.0)}, {"epoch": 1})
    assert [p.name for p in tmp_path.glob("state-*")] == ["state-000000002.safetensors"]
    loaded = load_training_state(tmp_path)
    assert loaded is not None
    assert loaded[1]["epoch"] == 1 and torch.equal(loaded[0]["w"], torch.full((2,), 2.0))
    (tmp_path / "state-000000002.safetensors").write_bytes(b"\0" * 10)
    with pytest.raises(TrainingStateError, match="does not match"):
        load_training_state(tmp_path)


@pytest.mark.parametrize("low_byte", [0x80, ord("P")])
def test_a_header_length_that_starts_like_a_pickle_or_a_zip_still_loads(
    tmp_path: Path, low_byte: int
) -> None:
    """The first byte of a safetensors file is its header length's low byte: 0x80 (a pickle's
    opcode) and 'P' (a zip's) are lengths like any other."""
    for n in range(1, 400):  # tensor names of growing length until the header length fits
        tensors = {"w" * n: torch.zeros(2)}
        path = tmp_path / f"net{n}.safetensors"
        save_tensors(path, tensors)
        if path.read_bytes()[0] == low_byte:
            break
    else:  # pragma: no cover - the length runs through every low byte
        pytest.fail(f"no header length with low byte {low_byte:#x}")
    assert torch.equal(load_tensors(path)["w" * n], torch.zeros(2))
