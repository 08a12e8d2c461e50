"""Splits by round: whole rounds are held out, never single samples.

Neighbouring grid points overlap (2 cm spacing, 32 mm camera view), so a split by sample would
put near-copies of test pairs into training. A round is held out when a hash of (seed, round)
falls below the test fraction: adding rounds to a growing dataset never moves an old round
between splits, so a checkpoint trained on an older version never saw a newer version's test
rounds.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence

from pydantic import BaseModel, Field


class Splits(BaseModel):
    train: list[int] = Field(description="round indices used for training")
    test: list[int] = Field(description="held-out round indices")
    rule: str = Field(description="how the test rounds were chosen")


def _unit_hash(seed: int, round_index: int) -> float:
    digest = hashlib.sha256(f"ssvtp-split:{seed}:{round_index}".encode()).digest()
    return int.from_bytes(digest[:8], "big") / 2**64


def split_rounds(
    rounds: Sequence[int],
    test_fraction: float = 0.1,
    seed: int = 0,
    test_rounds: Sequence[int] | None = None,
) -> Splits:
    """Train/test rounds. ``test_rounds`` given: exactly those (they must exist)."""
    available = sorted(set(rounds))
    if test_rounds is not None:
        missing = sorted(set(test_rounds) - set(available))
        if missing:
            raise ValueError(f"test rounds {missing} are not in the data (rounds: {available})")
        test = sorted(set(test_rounds))
        rule = "explicit"
    else:
        if not 0.0 <= test_fraction < 1.0:
            raise ValueError(f"test_fraction must be in [0, 1), got {test_fraction}")
        test = [r for r in available if _unit_hash(seed, r) < test_fraction]
        if not test and test_fraction > 0 and len(available) >= 2:
            # too few rounds for the fraction to pick one: hold out the lowest-hash round
            test = [min(available, key=lambda r: _unit_hash(seed, r))]
        rule = f"hash(seed={seed}, round) < {test_fraction}"
    return Splits(train=[r for r in available if r not in test], test=test, rule=rule)
