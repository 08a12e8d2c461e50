"""MoCo's momentum copies and queues: the copies follow their encoders, the queue is a ring."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from training.momentum import MomentumKeys


def encoders() -> dict[str, nn.Module]:
    torch.manual_seed(0)
    return {
        "vision": nn.Sequential(nn.Linear(3, 4), nn.BatchNorm1d(4)),
        "tactile": nn.Sequential(nn.Linear(5, 4), nn.BatchNorm1d(4)),
    }


def views(n: int = 6) -> dict[str, torch.Tensor]:
    return {"vision": torch.randn(n, 3), "tactile": torch.randn(n, 5)}


def test_the_copies_start_as_their_encoders_then_follow_by_the_momentum() -> None:
    nets = encoders()
    keys = MomentumKeys(nets, size=8, momentum=0.9, dim=4)
    with torch.no_grad():  # a parent's weights arrive after the copies were made
        for p in nets["vision"].parameters():
            p.add_(1.0)
    nets["vision"].get_buffer("1.running_mean").fill_(3.0)
    keys.eval()  # so that the forward pass leaves the copied statistics as they are
    keys.keys(nets, views())  # first call: the copies become their encoders
    copy, encoder = keys.copies["vision"], nets["vision"]
    for mine, theirs in zip(copy.parameters(), encoder.parameters(), strict=True):
        assert torch.equal(mine, theirs)
    assert torch.equal(copy.get_buffer("1.running_mean"), torch.full((4,), 3.0))
    assert not any(p.requires_grad for p in keys.copies.parameters())
    before = [p.clone() for p in keys.copies["vision"].parameters()]
    with torch.no_grad():
        for p in nets["vision"].parameters():
            p.add_(10.0)
    keys.keys(nets, views())
    for old, mine, theirs in zip(before, copy.parameters(), encoder.parameters(), strict=True):
        assert torch.allclose(mine, 0.9 * old + 0.1 * theirs)


def test_keys_carry_no_gradient() -> None:
    nets = encoders()
    keys = MomentumKeys(nets, size=8, momentum=0.99, dim=4)
    found = keys.keys(nets, views())
    assert found["vision"].shape == (6, 4) and not found["tactile"].requires_grad


def test_the_queue_is_a_ring_of_the_latest_keys() -> None:
    keys = MomentumKeys(encoders(), size=5, momentum=0.99, dim=4)
    assert keys.queue("vision").shape == (0, 4)

    def batch(first: int, n: int) -> dict[str, torch.Tensor]:
        rows = torch.arange(first, first + n, dtype=torch.float32)[:, None].expand(n, 4)
        return {"vision": rows, "tactile": -rows}

    keys.enqueue(batch(0, 3))
    assert keys.queue("vision")[:, 0].tolist() == [0, 1, 2]
    keys.enqueue(batch(3, 3))  # fills the ring, the oldest goes
    assert sorted(keys.queue("vision")[:, 0].tolist()) == [1, 2, 3, 4, 5]
    assert sorted(keys.queue("tactile")[:, 0].tolist()) == [-5, -4, -3, -2, -1]
    keys.enqueue(batch(10, 7))  # a batch larger than the ring keeps its last rows
    assert sorted(keys.queue("vision")[:, 0].tolist()) == [12, 13, 14, 15, 16]
    held = keys.queue("vision")
    keys.enqueue(batch(20, 1))
    assert 20 not in held[:, 0].tolist()  # what the loss was given is a copy


def test_bad_settings_and_mismatched_batches_are_refused() -> None:
    with pytest.raises(ValueError, match="at least one key"):
        MomentumKeys(encoders(), size=0, momentum=0.9, dim=4)
    with pytest.raises(ValueError, match="momentum"):
        MomentumKeys(encoders(), size=4, momentum=1.0, dim=4)
    keys = MomentumKeys(encoders(), size=4, momentum=0.9, dim=4)
    with pytest.raises(ValueError, match="one batch"):
        keys.enqueue({"vision": torch.zeros(2, 4), "tactile": torch.zeros(3, 4)})
