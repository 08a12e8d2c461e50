"""Anomaly detection on the real sim rig: the image-diff baseline finds the 3 mm knot, the SSVTP
runner runs end to end with a random tiny checkpoint, and success is the paper's criterion
(stopped, touching the anomaly) from ground truth on hand-placed stops."""

from __future__ import annotations

from pathlib import Path

import pytest

from hardware.base import ContactReading
from schemas.geometry import Pose
from tasks.anomaly import run_anomaly
from tasks.perception import Perception
from tasks.scene import EVAL_SEED_BASE, make_scene_rig
from tasks.scoring import stopped_on_target
from tasks.sim_setups import sim_setup, sim_world
from tasks.sliding import ReadingLog, SlideRecord
from tests.tasks.tiny_checkpoints import publish_tiny


@pytest.fixture(scope="module")
def perception(tmp_path_factory: pytest.TempPathFactory) -> Perception:
    root = tmp_path_factory.mktemp("anomaly")
    publish_tiny(root / "registry")
    return Perception.from_registry(root / "registry", "latest", root / "cache")


def test_image_diff_baseline_stops_on_the_3mm_knot(tmp_path: Path) -> None:
    rig = make_scene_rig("knot_3mm", EVAL_SEED_BASE)
    result = run_anomaly(None, rig, trial=0, method="image_diff", out_dir=tmp_path)
    assert result.success is True
    states = result.details["states"]
    assert states[:40] == ["warmup"] * 40 and states[-1] == "confirmed"
    assert result.details["stop_reason"] == "policy"
    # the paper's confirmation: 20 more readings at 20 % speed before the stop
    candidate = result.details["first_candidate"]
    assert candidate is not None and len(states) - 1 - candidate >= 20
    assert result.figure is not None and Path(result.figure).read_bytes()[:4] == b"\x89PNG"


def test_ssvtp_runner_runs_the_same_slide_with_a_tiny_checkpoint(perception: Perception) -> None:
    rig = make_scene_rig("knot_3mm", EVAL_SEED_BASE)
    result = run_anomaly(perception, rig, trial=1)
    assert result.task == "anomaly" and result.method == "ssvtp"
    assert result.preset == "knot_3mm" and result.seed == EVAL_SEED_BASE
    assert result.readings == len(result.trajectory) > 40
    assert result.success in (True, False)
    assert result.thresholds == {"history": 40.0, "threshold": 0.3, "confirm": 20.0}
    assert result.details["setup"]["trial"] == 1 and result.duration_s > 4.0


def test_success_is_stopping_while_touching_the_anomaly() -> None:
    rig = make_scene_rig("knot_3mm", EVAL_SEED_BASE)
    setup = sim_setup("anomaly", rig, 0)
    knot = next(f for f in sim_world(rig).surface.features if f.kind == "knot")
    truth = rig.capabilities.ground_truth
    press = ContactReading(Pose(x=0.0, y=0.0, z=0.0), 20.0, 0)

    def stopped_at(x: float, y: float, reason: str = "policy") -> bool | None:
        pose = Pose(x=x, y=y, z=0.0, yaw=setup.yaw)
        log = ReadingLog(0, 0, x, y, 20.0, "confirmed", 0.1, 0.0, pose)
        record = SlideRecord(press=press, readings=[log], stop_reason=reason)  # type: ignore[arg-type]
        return stopped_on_target(truth, record, setup.targets)

    assert stopped_at(knot.x, knot.y) is True
    assert stopped_at(knot.x + 0.004, knot.y) is True  # the 12 x 16 mm view still holds it
    assert stopped_at(knot.x + 0.03, knot.y) is False
    assert stopped_at(knot.x, knot.y, reason="path_end") is False  # ran past: not a detection
    assert stopped_on_target(None, SlideRecord(press=press), setup.targets) is None


def test_the_lump_slide_stays_on_the_foam_and_crosses_the_nut() -> None:
    rig = make_scene_rig("lump", EVAL_SEED_BASE)
    truth = rig.capabilities.ground_truth
    assert truth is not None
    for trial in range(4):
        setup = sim_setup("anomaly", rig, trial)
        assert setup.path_length() >= 0.045  # room for the 40-reading window first
        for x, y in [setup.start, *setup.path]:
            hits = truth.features_under(Pose(x=x, y=y, z=0.0, yaw=setup.yaw), 0.012, 0.016)
            assert any(h.kind == "foam" and h.overlap == 1.0 for h in hits)
        nut = setup.path[1]
        hits = truth.features_under(Pose(x=nut[0], y=nut[1], z=0.0), 0.012, 0.016)
        assert any(setup.targets[0].matches(h) for h in hits)
