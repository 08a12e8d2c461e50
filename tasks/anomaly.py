"""Anomaly detection by sliding (paper IV-D, V-A "Anomaly Detection").

The sensor slides along the setup's path; each tactile reading is embedded with the checkpoint's
tactile encoder and :class:`~tasks.primitives.AnomalyDetector` compares it with a window of the
last 40 normal readings (m1 = 0.3, n1 = 20, 20 % speed while confirming). The baseline
(``method="image_diff"``) runs the same window and confirmation on the RMS pixel distance of the
raw tactile images (:class:`~tasks.baselines.ImageDiffAnomalyDetector`); it needs no checkpoint.

Success (ground truth): the robot stopped, confirmed, with a target (the knot, the nut) under
the tactile footprint (:func:`tasks.scoring.stopped_on_target`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from hardware.registry import Rig
from tasks.baselines import DEFAULT_DIFF_THRESHOLD, ImageDiffAnomalyDetector
from tasks.errors import TaskError
from tasks.perception import U8, Perception, trial_background
from tasks.primitives import AnomalyDetector, Decision
from tasks.results import TaskResult
from tasks.scoring import stopped_on_target
from tasks.sim_setups import sim_setup
from tasks.sliding import (
    Command,
    Policy,
    Reading,
    SlideConfig,
    TaskSetup,
    rig_session,
    scene_of,
    slide,
    slide_details,
)
from tasks.trajectory_figure import write_trajectory_figure

AnomalyMethod = Literal["ssvtp", "image_diff"]
ANOMALY_METHODS: tuple[str, ...] = ("ssvtp", "image_diff")
FIGURE_NAME = "trajectory.png"


def decision_command(decision: Decision) -> Command:
    """A detector's decision as the sliding loop's command (keep to the path)."""
    return Command(
        stop=decision.stop,
        speed_factor=decision.speed_factor,
        state=decision.state,
        score=decision.score,
    )


def embedding_anomaly_policy(
    perception: Perception, detector: AnomalyDetector, background: U8 | None = None
) -> Policy:
    """Each reading embedded with the tactile encoder (against the trial's no-contact frame
    where the checkpoint takes contact images), then the detector's rule."""

    def policy(reading: Reading) -> Command:
        frame = reading.frame
        embedding = perception.embed_tactile(frame.image, frame.mm_per_px, background)
        return decision_command(detector.update(embedding))

    return policy


def image_diff_policy(detector: ImageDiffAnomalyDetector) -> Policy:
    def policy(reading: Reading) -> Command:
        return decision_command(detector.update(reading.frame.image))

    return policy


def run_anomaly(
    perception: Perception | None,
    rig: Rig,
    setup: TaskSetup | None = None,
    *,
    trial: int = 0,
    method: AnomalyMethod = "ssvtp",
    history: int = 40,
    threshold: float | None = None,
    confirm: int = 20,
    slide_config: SlideConfig | None = None,
    out_dir: Path | None = None,
) -> TaskResult:
    """One anomaly-detection trial; ``setup`` defaults to the sim's trial ``trial``.

    ``threshold``: m1 for ``ssvtp`` (default 0.3, a cosine similarity), the RMS pixel distance
    for ``image_diff`` (default :data:`~tasks.baselines.DEFAULT_DIFF_THRESHOLD`). With
    ``out_dir`` the trajectory figure is written there (costs an overview capture).
    """
    if method not in ANOMALY_METHODS:
        raise TaskError(f"unknown anomaly method {method!r}; choose {', '.join(ANOMALY_METHODS)}")
    with rig_session(rig):
        setup = setup or sim_setup("anomaly", rig, trial)
        if method == "ssvtp":
            if perception is None:
                raise TaskError("anomaly detection with method 'ssvtp' needs a checkpoint")
            m1 = 0.3 if threshold is None else threshold
            background = trial_background(perception, rig, setup.start, setup.yaw)
            detector = AnomalyDetector(history, m1, confirm)
            policy = embedding_anomaly_policy(perception, detector, background)
        else:
            m1 = DEFAULT_DIFF_THRESHOLD if threshold is None else threshold
            policy = image_diff_policy(ImageDiffAnomalyDetector(history, m1, confirm))
        thresholds = {"history": float(history), "threshold": m1, "confirm": float(confirm)}
        return slide_to_stop(
            "anomaly", method, rig, setup, policy, thresholds, slide_config, out_dir
        )


def slide_to_stop(
    task: Literal["anomaly", "search"],
    method: str,
    rig: Rig,
    setup: TaskSetup,
    policy: Policy,
    thresholds: dict[str, float],
    slide_config: SlideConfig | None,
    out_dir: Path | None,
    details_extra: dict[str, float | str] | None = None,
) -> TaskResult:
    """What anomaly detection and feature search share once their policy is built: slide until
    the policy stops, score the stop against ground truth, draw the figure, report."""
    record = slide(
        rig,
        setup.start,
        setup.yaw,
        policy,
        setup.path,
        config=slide_config,
        max_distance_m=setup.max_distance_m,
    )
    success = stopped_on_target(rig.capabilities.ground_truth, record, setup.targets)
    preset, seed = scene_of(rig)
    figure = None
    if out_dir is not None:
        title = f"{task} {method} {preset} seed {seed} trial {setup.trial}: " + (
            "n/a" if success is None else "success" if success else "failure"
        )
        figure = write_trajectory_figure(rig, record, setup, out_dir / FIGURE_NAME, title)
    last = record.last
    return TaskResult(
        task=task,
        method=method,
        preset=preset,
        seed=seed,
        success=success,
        stopped_at=(last.x, last.y) if last is not None else None,
        trajectory=record.trajectory,
        readings=len(record.readings),
        duration_s=record.duration_s,
        thresholds=thresholds,
        details={**slide_details(record, setup), **(details_extra or {})},
        figure=str(figure) if figure is not None else None,
    )
