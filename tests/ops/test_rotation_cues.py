"""``ops/bench/rotation_cues.py``: the structure-tensor orientation it compares across a pair."""

from __future__ import annotations

import numpy as np
import pytest
from rotation_cues import orientation

SIZE = 96


def _stripes(angle_deg: float, period_px: float = 12.0) -> np.ndarray:
    """Sinusoidal stripes whose intensity changes along ``angle_deg`` (x right, y down)."""
    yy, xx = np.mgrid[0:SIZE, 0:SIZE].astype(np.float32)
    a = np.radians(angle_deg)
    phase = (xx * np.cos(a) + yy * np.sin(a)) * 2 * np.pi / period_px
    stripes: np.ndarray = (128 + 100 * np.sin(phase)).astype(np.float32)
    return stripes


@pytest.mark.parametrize("angle", [0.0, 30.0, 90.0, 135.0])
def test_stripes_give_their_gradient_direction_and_full_coherence(angle: float) -> None:
    found, coherence = orientation(_stripes(angle))
    difference = (found - angle + 90.0) % 180.0 - 90.0  # mod 180: a line has no head
    assert abs(difference) < 2.0
    assert coherence > 0.9


def test_a_turn_of_the_image_turns_the_orientation_mod_180() -> None:
    image = _stripes(20.0)
    turned = np.ascontiguousarray(np.rot90(image))  # 90 degrees: x <- y, y <- -x
    a, _ = orientation(image)
    b, _ = orientation(turned)
    assert abs((a - b) % 180.0 - 90.0) < 2.0


def test_noise_has_no_orientation_to_speak_of() -> None:
    noise = np.random.default_rng(0).normal(128, 30, (SIZE, SIZE)).astype(np.float32)
    _, coherence = orientation(noise)
    assert coherence < 0.2
