"""Epoch batches: a seeded permutation, split over ranks, with an optional share of one round."""

from __future__ import annotations

from collections import Counter

import pytest
import torch

from training.distributed import DistContext
from training.trainer import EpochBatches

CPU = torch.device("cpu")
ROUNDS = [i // 100 for i in range(1000)]  # ten rounds of 100 samples


def _epoch(sampler: EpochBatches, epoch: int = 0) -> list[list[int]]:
    sampler.set_epoch(epoch)
    return list(sampler)


def test_plain_batches_are_a_permutation_without_its_incomplete_tail() -> None:
    batches = _epoch(EpochBatches(1000, 64, seed=1, context=DistContext(0, 1, 0, CPU)))
    assert len(batches) == 15 and all(len(b) == 64 for b in batches)
    assert len({i for b in batches for i in b}) == 15 * 64


def test_a_share_of_each_batch_comes_from_one_round_and_no_sample_repeats() -> None:
    sampler = EpochBatches(
        1000, 64, seed=1, context=DistContext(0, 1, 0, CPU), groups=ROUNDS, same_round_share=0.5
    )
    batches = _epoch(sampler)
    assert len(batches) == 15
    largest = [Counter(ROUNDS[i] for i in batch).most_common(1)[0][1] for batch in batches]
    assert all(len(b) == 64 and len(set(b)) == 64 for b in batches)
    assert sum(n >= 32 for n in largest) >= 11  # late in the epoch rounds run short
    assert len({i for b in batches for i in b}) == 15 * 64  # each sample at most once an epoch
    plain = _epoch(EpochBatches(1000, 64, seed=1, context=DistContext(0, 1, 0, CPU)))
    assert max(Counter(ROUNDS[i] for i in plain[0]).values()) < 20  # what a random batch holds


def test_same_round_batches_are_seeded_and_split_over_ranks() -> None:
    def rank(r: int) -> list[list[int]]:
        context = DistContext(r, 2, r, CPU)
        return _epoch(EpochBatches(1000, 64, 3, context, ROUNDS, 0.5), epoch=2)

    first, second = rank(0), rank(1)
    assert first == rank(0) and first != second
    for a, b in zip(first, second, strict=True):
        assert len(a) == len(b) == 32 and not set(a) & set(b)
    sampler = EpochBatches(1000, 64, 3, DistContext(0, 1, 0, CPU), ROUNDS, 0.5)
    assert _epoch(sampler, 1) != _epoch(sampler, 2)  # a new draw every epoch


def test_group_labels_must_cover_every_sample() -> None:
    with pytest.raises(ValueError, match="group labels"):
        EpochBatches(1000, 64, 0, DistContext(0, 1, 0, CPU), ROUNDS[:10], 0.5)


def test_with_positions_the_round_share_comes_as_clusters_of_neighbours() -> None:
    # each round a 10 x 10 grid at 2 cm, as the collector's
    grid = [(0.02 * (i % 10), 0.02 * ((i // 10) % 10)) for i in range(1000)]
    ctx = DistContext(0, 1, 0, CPU)
    sampler = EpochBatches(
        1000, 64, seed=1, context=ctx, groups=ROUNDS, same_round_share=0.5,
        positions=grid, neighbours=8,
    )  # fmt: skip
    batches = _epoch(sampler)
    assert all(len(b) == 64 and len(set(b)) == 64 for b in batches)
    assert len({i for b in batches for i in b}) == 15 * 64  # still each sample at most once

    def spread(cluster: list[int]) -> float:
        xy = torch.tensor([grid[i] for i in cluster])
        return float(torch.cdist(xy, xy).max())

    first = batches[0][:32]  # the round's share: four clusters of 8
    assert len({ROUNDS[i] for i in first}) == 1
    clusters = [first[k : k + 8] for k in range(0, 32, 8)]
    assert max(spread(c) for c in clusters) <= 0.07  # 8 nearest on a 2 cm grid: within 7 cm
    plain = EpochBatches(1000, 64, seed=1, context=ctx, groups=ROUNDS, same_round_share=0.5)
    random_share = _epoch(plain)[0][:32]
    assert spread(random_share[:8]) > 0.07  # a round's pairs at random lie across its surface
    # without positions the setting changes nothing
    again = EpochBatches(
        1000, 64, seed=1, context=ctx, groups=ROUNDS, same_round_share=0.5, neighbours=8
    )
    assert _epoch(again) == _epoch(plain)
