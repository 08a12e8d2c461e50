"""Collection surfaces: the configured object rates, garments, and rebuilding a round's surface."""

from __future__ import annotations

from collections import Counter
from itertools import pairwise

import numpy as np
import pytest
from pydantic import ValidationError

from hardware.sim.scenes import build_surface, round_surface
from hardware.sim.surface import Button, FabricPatch, Seam, Strand, Zipper
from schemas.rig import RigConfig
from schemas.sim import SceneConfig


def test_default_rates_keep_the_layouts_collected_before_rates_existed() -> None:
    # the description of seed 3 as the uniform draw over the historical kinds laid it out
    assert build_surface(SceneConfig(seed=3)).description == (
        "random seed 3: 15 objects (2-hole button 10 mm, 4-hole button 22 mm, black thread, "
        "denim fabric, knit fabric, terry fabric, terry towel, zipper)"
    )


def test_rates_decide_what_is_laid_out() -> None:
    only_towels = SceneConfig(object_rates={"towel": 1.0})
    for seed in range(3):
        surface = build_surface(only_towels.model_copy(update={"seed": seed}))
        assert {o.kind for o in surface.objects} == {"towel"}
    mostly_cables = SceneConfig(object_rates={"cable": 9.0, "towel": 1.0})
    kinds = Counter(
        o.kind
        for seed in range(10)
        for o in build_surface(mostly_cables.model_copy(update={"seed": seed})).objects
    )
    assert kinds["cable"] > 4 * kinds["towel"]


def test_a_garment_carries_its_seams_and_sometimes_buttons_or_a_zipper() -> None:
    garments = SceneConfig(object_rates={"garment": 1.0}, min_objects=3, max_objects=3)
    seen: Counter[str] = Counter()
    for seed in range(12):
        surface = build_surface(garments.model_copy(update={"seed": seed}))
        panels = [o for o in surface.objects if isinstance(o, FabricPatch)]
        assert len(panels) == 3 and all(p.label.endswith("garment") for p in panels)
        for obj in surface.objects:
            seen[type(obj).__name__] += 1
    assert 3 * 12 <= seen["Seam"] <= 2 * 3 * 12  # one or two per garment
    assert seen[Button.__name__] > 0 and seen[Zipper.__name__] > 0
    seam = next(o for o in surface.objects if isinstance(o, Seam))
    assert seam.features()[0].polyline is not None  # ground truth for rotation and following


def test_a_knotted_thread_carries_knots_of_one_to_three_mm_along_it() -> None:
    knotted = SceneConfig(object_rates={"knotted_thread": 1.0}, min_objects=4, max_objects=4)
    sizes: Counter[float] = Counter()
    for seed in range(6):
        surface = build_surface(knotted.model_copy(update={"seed": seed}))
        for strand in surface.objects:
            assert isinstance(strand, Strand) and strand.kind == "thread"
            at = [a for a, _ in strand.knots]
            assert len(at) >= 2 and at[0] >= 0.01 and at[-1] <= strand.line.length - 0.01
            assert all(0.015 <= b - a <= 0.03 for a, b in pairwise(at))
            sizes.update(round(d * 1000, 3) for _, d in strand.knots)
        knots = [f for f in surface.features if f.kind == "knot"]
        assert len(knots) == sum(len(o.knots) for o in surface.objects if isinstance(o, Strand))
    assert set(sizes) == {1.0, 2.0, 3.0}  # the evaluation's 1 and 3 mm knots, and between


def test_rates_are_validated() -> None:
    with pytest.raises(ValidationError, match="negative"):
        SceneConfig(object_rates={"towel": -1.0})
    with pytest.raises(ValidationError, match="positive"):
        SceneConfig(object_rates={"towel": 0.0})
    with pytest.raises(ValidationError):
        SceneConfig.model_validate({"object_rates": {"sofa": 1.0}})


def test_round_surface_rebuilds_with_the_recorded_scene() -> None:
    scene = SceneConfig(object_rates={"garment": 2.0, "cable": 1.0}, seed=0)
    built = build_surface(scene.model_copy(update={"seed": 41}))
    assert round_surface(scene, 41).description == built.description
    before_bound = build_surface(SceneConfig(seed=41, max_height_m=None))
    assert round_surface(None, 41).description == before_bound.description


def test_no_layout_rises_above_the_scenes_height_bound() -> None:
    """What the collector's safe height relies on: stacks of towels, garments and foam stay
    below max_height_m (the rig's max_feature_height), as the shards recorded before it did
    not (a foam block on a ruffle reached 17.9 mm)."""
    crowded = SceneConfig(
        object_rates={"towel": 3.0, "foam": 2.0, "ruffle": 2.0, "garment": 3.0},
        min_objects=15,
        max_objects=15,
    )
    for seed in range(8):
        surface = build_surface(crowded.model_copy(update={"seed": seed}))
        for obj in surface.objects:
            x0, y0, x1, y1 = obj.bbox
            xs, ys = np.meshgrid(np.linspace(x0, x1, 80), np.linspace(y0, y1, 80))
            top = surface.sample(xs.ravel().astype(np.float32), ys.ravel().astype(np.float32))
            assert float(top.height.max()) < 0.012, (seed, obj.label)
    unchecked = crowded.model_copy(update={"max_height_m": None})
    tops = [
        float(s.sample(*_grid(0.5)).height.max())
        for s in (build_surface(unchecked.model_copy(update={"seed": k})) for k in range(8))
    ]
    assert max(tops) > 0.013  # without the bound these layouts do stack above it


def _grid(size: float) -> tuple[np.ndarray, np.ndarray]:
    xs, ys = np.meshgrid(np.linspace(0, size, 400), np.linspace(0, size, 400))
    return xs.ravel().astype(np.float32), ys.ravel().astype(np.float32)


def test_a_foam_block_is_at_most_a_centimetre() -> None:
    lump = build_surface(SceneConfig(preset="lump", seed=1))
    assert 0.010 < float(lump.sample(*_grid(0.5)).height.max()) < 0.012


def test_a_scene_bound_above_the_rigs_safe_height_is_refused() -> None:
    with pytest.raises(ValidationError, match="max_feature_height"):
        RigConfig.model_validate({"sim": {"scene": {"max_height_m": 0.02}}})
