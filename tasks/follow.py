"""Edge following from a visual reference (paper IV-D "Edge Following", V-A).

The rig's camera takes the reference image over the setup's capture point; the setup's
``shot.direction`` says which way to follow in that image. The runner turns the reference view
by minus that direction, so the feature runs along the view's +x axis (the convention of
:class:`~tasks.primitives.EdgeFollower`). The two views shifted half the view's width left and
right of the direction (the content moved, as :func:`~tasks.primitives.reference_shifts_mm`
defines them) are taken by the camera itself, moved half a view the other way
(:func:`reference_shots`): shifting the 32 mm frame digitally would show black corners once the
view is turned, and the network never saw those. At each reading the
rotation network scores the tactile view against the three; the follower smooths the heading
(lambda = 0.8) and picks the centering offset; the step goes along R^ + gain * T in the tool
frame, turned into the workspace by the slide's fixed yaw (the tool does not turn: see
:mod:`tasks.sliding`).

Baseline (``method="ellipse"``): PyTouch's contact ellipse against a no-contact background
taken just before the press, moving along its major axis (the sign nearest the previous
heading); no contact ellipse ends the run (the baseline has lost the feature). It needs no
checkpoint and no reference image, only the direction to start in.

Score (ground truth): the share of the feature followed before contact with it was lost
(:func:`tasks.scoring.followed_share`); the experimenter's monitor stops the slide once the
footprint has missed the feature for 3 readings or reached its end.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Literal

import numpy as np
import numpy.typing as npt

from hardware.base import CameraFrame, TactileFrame
from hardware.registry import Rig
from tasks.anomaly import FIGURE_NAME
from tasks.baselines import EllipseFollower
from tasks.errors import TaskError
from tasks.perception import Perception, PerceptionError, trial_background
from tasks.primitives import EdgeFollower, HalfTurn, wrap_angle
from tasks.results import TaskResult
from tasks.scoring import LOST_READINGS, FollowMonitor, followed_share, touches
from tasks.sim_setups import sim_setup
from tasks.sliding import (
    CameraShot,
    Command,
    Monitor,
    Policy,
    Reading,
    SlideConfig,
    TaskSetup,
    background_at,
    capture_camera,
    rig_session,
    scene_of,
    slide,
    slide_details,
)
from tasks.trajectory_figure import write_trajectory_figure

U8 = npt.NDArray[np.uint8]
FollowMethod = Literal["ssvtp", "ellipse"]
FOLLOW_METHODS: tuple[str, ...] = ("ssvtp", "ellipse")


def reference_shots(shot: CameraShot, field_mm: float) -> list[CameraShot]:
    """The capture points of the centre, left and right reference views.

    The left view shows the content moved half a view to the left of the direction to follow,
    i.e. what the camera sees from half a view to the right of the capture point (and the
    other way round). Directions: ``shot.direction`` is in the image (tool) frame, turned into
    the workspace by the capture yaw.
    """
    heading = shot.yaw + shot.direction
    left_x, left_y = -math.sin(heading), math.cos(heading)  # unit normal, left of the heading
    half = field_mm / 2000.0
    return [
        shot,
        shot.model_copy(update={"x": shot.x - half * left_x, "y": shot.y - half * left_y}),
        shot.model_copy(update={"x": shot.x + half * left_x, "y": shot.y + half * left_y}),
    ]


def reference_views(
    perception: Perception, frames: list[CameraFrame], direction: float
) -> list[U8]:
    """Views of the centre, left and right reference frames, each turned so the direction to
    follow (radians in the image frame) runs along the view's +x axis."""
    angle = -math.degrees(direction)
    return [perception.vision_view(f.image, f.mm_per_px, angle) for f in frames]


def rotation_policy(
    perception: Perception,
    views: list[U8],
    follower: EdgeFollower,
    yaw: float,
    lateral_gain: float,
    background: U8 | None = None,
) -> Policy:
    """The rotation network on (reference views, this tactile view) -> the follower's step."""

    def policy(reading: Reading) -> Command:
        frame = reading.frame
        tactile = perception.tactile_view(frame.image, frame.mm_per_px, background=background)
        prediction = perception.rotation(views, [tactile])
        probs = prediction.probs.numpy()
        confidence = prediction.confidence.numpy()
        command = follower.update(probs[0], float(confidence[1]), float(confidence[2]))
        dx, dy = command.direction(lateral_gain)
        return Command(
            direction=wrap_angle(yaw + math.atan2(dy, dx)),
            state="follow",
            score=command.confidence,
        )

    return policy


def ellipse_policy(follower: EllipseFollower, background: TactileFrame, yaw: float) -> Policy:
    def policy(reading: Reading) -> Command:
        command = follower.update(reading.frame.image, background.image)
        if command is None:
            return Command(stop=True, state="no_contact")
        return Command(
            direction=wrap_angle(yaw + command.heading), state="follow", score=command.confidence
        )

    return policy


def run_follow(
    perception: Perception | None,
    rig: Rig,
    setup: TaskSetup | None = None,
    *,
    trial: int = 0,
    method: FollowMethod = "ssvtp",
    smoothing: float = 0.8,
    lateral_gain: float = 1.0,
    lost_readings: int = LOST_READINGS,
    half_turn: HalfTurn = "fold",
    slide_config: SlideConfig | None = None,
    out_dir: Path | None = None,
) -> TaskResult:
    """One edge-following trial; ``setup`` defaults to the sim's trial ``trial``.

    ``lateral_gain`` scales the centering offset T in the step direction R^ + gain * T (1: the
    paper's plain sum). ``lost_readings``: misses in a row that end contact with the feature.
    ``half_turn``: how the follower tells the two senses of a line apart
    (:class:`~tasks.primitives.EdgeFollower`).
    """
    if method not in FOLLOW_METHODS:
        raise TaskError(f"unknown follow method {method!r}; choose {', '.join(FOLLOW_METHODS)}")
    if method == "ssvtp":
        if perception is None:
            raise TaskError("edge following with method 'ssvtp' needs a checkpoint")
        if perception.checkpoint.rotation is None:
            raise PerceptionError(
                f"checkpoint {perception.version} has no rotation network; edge following "
                f"needs one (or use --method ellipse)"
            )
        if half_turn == "twin" and perception.checkpoint.manifest.model.rotation_period_deg == 180:
            raise TaskError(
                f"checkpoint {perception.version}'s rotation network was trained modulo 180 "
                "degrees: it does not tell a line's two senses apart, so follow with "
                "half_turn='fold'"
            )
    with rig_session(rig):
        setup = setup or sim_setup("follow", rig, trial)
        shot: CameraShot | None = setup.shot
        if shot is None:
            raise TaskError("edge following needs a reference capture point (setup.shot)")
        start_heading = wrap_angle(shot.yaw + shot.direction - setup.yaw)  # tool frame
        policy: Policy
        if method == "ssvtp" and perception is not None:
            frames = [capture_camera(rig, s) for s in reference_shots(shot, perception.field_mm)]
            views = reference_views(perception, frames, shot.direction)
            follower = EdgeFollower(
                smoothing,
                perception.config.rotation_bins,
                initial_heading=start_heading,
                half_turn=half_turn,
            )
            no_contact = trial_background(perception, rig, setup.start, setup.yaw)
            policy = rotation_policy(
                perception, views, follower, setup.yaw, lateral_gain, no_contact
            )
        else:
            background = background_at(rig, setup.start, setup.yaw)
            policy = ellipse_policy(EllipseFollower(start_heading), background, setup.yaw)
        truth = rig.capabilities.ground_truth
        target = setup.targets[0] if setup.targets else None
        monitor: Monitor | None = None
        follow_monitor: FollowMonitor | None = None
        if truth is not None and target is not None and len(target.line) >= 2:
            follow_monitor = FollowMonitor(truth, target, lost_readings)
            monitor = follow_monitor
        record = slide(
            rig,
            setup.start,
            setup.yaw,
            policy,
            None,
            config=slide_config,
            monitor=monitor,
            max_distance_m=setup.max_distance_m,
        )
        score: float | None = None
        scoring: dict[str, object] = {}
        if truth is not None and target is not None and len(target.line) >= 2:
            touching = [
                r.true_pose is not None and touches(truth, r.true_pose, record.footprint, [target])
                for r in record.readings
            ]
            followed, score = followed_share(
                setup.start, record.trajectory, touching, target.line, lost_readings
            )
            scoring = {
                "followed_m": followed,
                "touching": touching,
                "reached_end": follow_monitor is not None and follow_monitor.reached_end,
            }
        preset, seed = scene_of(rig)
        figure = None
        if out_dir is not None:
            shown = "n/a" if score is None else f"{100 * score:.0f} % followed"
            title = f"follow {method} {preset} seed {seed} trial {setup.trial}: {shown}"
            figure = write_trajectory_figure(rig, record, setup, out_dir / FIGURE_NAME, title)
    last = record.last
    return TaskResult(
        task="follow",
        method=method,
        preset=preset,
        seed=seed,
        success=None,
        score=score,
        stopped_at=(last.x, last.y) if last is not None else None,
        trajectory=record.trajectory,
        readings=len(record.readings),
        duration_s=record.duration_s,
        thresholds={
            "smoothing": smoothing,
            "lateral_gain": lateral_gain,
            "lost_readings": float(lost_readings),
        },
        details={
            **slide_details(record, setup),
            **scoring,
            **({"half_turn": half_turn} if method == "ssvtp" else {}),
        },
        figure=str(figure) if figure is not None else None,
    )
