"""The shared sliding loop of the three active tasks (paper V-A), and what an experimenter gives.

A slide: the tactile sensor goes over the start point at the safe height, a guarded descent
stamps to the rig's stamp force (20 N), and then the sensor slides at 1 cm/s with a tactile
reading every 0.1 s of motion (10 Hz). Each step is one blocking ``move_to`` of
``speed * speed_factor * period`` (1 mm at full speed, 0.2 mm at the 20 % a candidate asks for)
at the pad height of the press, then a tactile reading that a policy turns into the next
:class:`Command`. The slide ends when the policy says stop, the path ends, a monitor (the
experimenter's stop rule, e.g. "off the feature") says so, contact is lost for good, the step
limit or the robot-time limit is reached, or the arm stops protectively.

Why constant pad height: the paper used plain position control ("sufficient to maintain
consistent contact on the flat surfaces we test on"), so a bump is felt as a rise in force and
depth, which is part of what the detectors see. The sim's task scenes are not all flat (a towel
over a towel, a 2.5 mm button, a 6 mm ruffle), and at constant height those would press past
the arm's 60 N protective limit or lift off. So the slide has a *guard*, not a force servo:
while the force stays inside ``restamp_band`` (5-30 N for 20 N) the height is left alone; a
reading outside it re-stamps there (lift until below the stamp force, guarded descent back to
it) before the next step. Each re-stamp is recorded. ``restamp_band=None`` is the paper's pure
position control.

Direction of motion vs yaw: the tool yaw stays fixed for the whole slide (the tactile image's
frame is the tool frame, so a policy's headings are relative to a frame that does not turn);
edge following changes the direction of motion, not the yaw. Headings in :class:`Command` are
workspace angles (radians, counter-clockwise from +x).

Contact: a reading whose force is below ``contact_lost_n`` is recorded as contact lost (and, with
the guard, followed by a guarded descent; if that finds nothing within ``regain_travel_m``, the
slide ends with "contact_lost").
"""

from __future__ import annotations

import contextlib
import itertools
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

from pydantic import BaseModel, ConfigDict, Field

from hardware.base import CameraFrame, ContactReading, FeatureHit, TactileFrame
from hardware.errors import ContactNotFoundError, HardwareError, ProtectiveStopError
from hardware.registry import Rig
from schemas.geometry import Pose
from tasks.motion import look_at, press_at, rise_to, safe_height
from tasks.results import TaskName

Point = tuple[float, float]

SLIDE_SPEED = 0.01  # m/s, the paper's sliding speed
READING_RATE_HZ = 10.0  # the paper's tactile reading rate
StopReason = Literal[
    "policy",
    "path_end",
    "monitor",
    "contact_lost",
    "max_readings",
    "max_distance",
    "timeout",
    "workspace",
    "protective_stop",
]


# --- what the experimenter provides -----------------------------------------------------------


class FeatureRef(BaseModel):
    """A feature on the surface the task is about, as ground truth names it.

    ``object_id`` and ``kind`` match a :class:`~hardware.base.FeatureHit` (a knot shares its
    thread's object id, so the kind is needed); ``label`` narrows it further when given (one
    towel edge of four). ``line`` is the feature's centreline (edge following measures progress
    along it) and ``outline`` a closed polygon around it, both workspace metres; a real rig's
    operator may measure them, the sim takes them from its surface. They are for scoring
    progress and drawing, never seen by a policy.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    object_id: int
    kind: str
    label: str | None = None
    line: list[Point] = Field(default_factory=list)
    outline: list[Point] = Field(default_factory=list)

    def matches(self, hit: FeatureHit) -> bool:
        return (
            hit.object_id == self.object_id
            and hit.kind == self.kind
            and (self.label is None or hit.label == self.label)
        )


class CameraShot(BaseModel):
    """Where the rig's own camera takes the query (search) or reference (follow) image.

    The camera is moved over (x, y) at tool yaw ``yaw`` and one frame is read, as an operator
    would capture it. ``direction`` (follow only) is the direction to follow *in that image*:
    radians counter-clockwise from the image's +x axis (its columns; up on screen is +90
    degrees), i.e. the tool frame at capture time.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    x: float
    y: float
    yaw: float = 0.0
    direction: float = 0.0


class TaskSetup(BaseModel):
    """One trial of a sliding task: everything the experimenter provides, nothing learned.

    ``start``: where the press begins (workspace x, y in metres); ``yaw``: the tool yaw for the
    whole slide; ``path``: the waypoints after ``start`` the sensor slides through (anomaly,
    search; empty for following, where the policy steers); ``shot``: the query or reference
    image's capture point; ``targets``: ground truth for scoring (any one counts; empty on a rig
    without ground truth); ``max_distance_m``: a bound on the slide length.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    task: TaskName
    trial: int = 0
    start: Point
    yaw: float = 0.0
    path: list[Point] = Field(default_factory=list)
    shot: CameraShot | None = None
    targets: list[FeatureRef] = Field(default_factory=list)
    max_distance_m: float = Field(0.3, gt=0)
    note: str = ""

    def path_length(self) -> float:
        points = [self.start, *self.path]
        return sum(math.dist(a, b) for a, b in itertools.pairwise(points))


# --- what a policy sees and says --------------------------------------------------------------


@dataclass(frozen=True)
class Reading:
    """One tactile reading during a slide."""

    index: int
    frame: TactileFrame
    pose: Pose  # measured TCP (the tactile contact centre)
    force_n: float
    time_ns: int
    travelled_m: float


@dataclass(frozen=True)
class Command:
    """A policy's answer to one reading.

    ``direction``: workspace heading (radians) of the next step; ``None`` follows the setup's
    path. ``state`` and ``score`` are recorded for reports and figures.
    """

    stop: bool = False
    speed_factor: float = 1.0
    direction: float | None = None
    state: str = "normal"
    score: float = math.nan


class Policy(Protocol):
    def __call__(self, reading: Reading) -> Command: ...


Monitor = Callable[[Reading], bool]  # True: the experimenter stops the slide here


@dataclass(frozen=True)
class SlideConfig:
    """How a slide moves. Defaults: the paper's 1 cm/s and 10 Hz."""

    speed: float = SLIDE_SPEED
    rate_hz: float = READING_RATE_HZ
    accel: float = 1.2  # m/s^2: reaches 1 cm/s in under 10 ms, so steps take ~0.1 s
    max_readings: int = 1000
    timeout_s: float = 300.0  # robot time of the slide (after the press)
    contact_lost_n: float = 1.0
    restamp_band: tuple[float, float] | None = (0.25, 1.5)  # x stamp force; None: never
    regain_travel_m: float = 0.005
    lift_step_m: float = 0.0002

    @property
    def step_m(self) -> float:
        return self.speed / self.rate_hz


@dataclass(frozen=True)
class ReadingLog:
    """What is kept of a reading once the policy has seen it (no image)."""

    index: int
    time_ns: int
    x: float
    y: float
    force_n: float
    state: str
    score: float
    speed_factor: float
    true_pose: Pose | None  # ground truth's tactile pose, where the rig has it


@dataclass
class SlideRecord:
    """A finished slide: its readings in order, why it ended, and what happened on the way."""

    press: ContactReading
    readings: list[ReadingLog] = field(default_factory=list)
    stop_reason: StopReason = "path_end"
    stop_detail: str = ""
    started_ns: int = 0
    ended_ns: int = 0
    contact_lost: list[int] = field(default_factory=list)  # reading indices
    restamps: list[int] = field(default_factory=list)  # reading indices
    footprint: tuple[float, float] = (0.012, 0.016)  # of the frames read, see footprint_m

    @property
    def duration_s(self) -> float:
        return (self.ended_ns - self.started_ns) / 1e9

    @property
    def trajectory(self) -> list[Point]:
        return [(r.x, r.y) for r in self.readings]

    @property
    def last(self) -> ReadingLog | None:
        return self.readings[-1] if self.readings else None


# --- heights and camera shots -----------------------------------------------------------------


def capture_camera(rig: Rig, shot: CameraShot) -> CameraFrame:
    """One camera frame centred on ``shot`` (the collector's camera placement)."""
    return look_at(rig, shot.x, shot.y, shot.yaw)


def background_at(rig: Rig, point: Point, yaw: float, frames: int = 8) -> TactileFrame:
    """A no-contact tactile background at the safe height over ``point`` (the ellipse
    baseline's reference, taken just before the slide as PyTouch takes it)."""
    z = safe_height(rig)
    rise_to(rig, z)
    motion = rig.config.motion
    rig.arm.move_to(
        Pose(x=point[0], y=point[1], z=z, yaw=yaw), motion.travel_speed, motion.travel_accel
    )
    return rig.tactile.read_background(frames)


def footprint_m(frame: TactileFrame) -> tuple[float, float]:
    """(width along tool x, height along tool y) of the tactile view: 12 x 16 mm on a DIGIT."""
    rows, cols = frame.image.shape[:2]
    return cols * frame.mm_per_px / 1000.0, rows * frame.mm_per_px / 1000.0


# --- the loop ---------------------------------------------------------------------------------


class _PathCursor:
    """Arc-length position along start + waypoints."""

    def __init__(self, start: Point, path: list[Point]) -> None:
        self.points = [start, *path]
        self.s = 0.0
        self.length = sum(math.dist(a, b) for a, b in itertools.pairwise(self.points))

    @property
    def done(self) -> bool:
        return self.s >= self.length - 1e-9

    def advance(self, step: float) -> Point:
        self.s = min(self.length, self.s + step)
        remaining = self.s
        for a, b in itertools.pairwise(self.points):
            seg = math.dist(a, b)
            if remaining <= seg and seg > 0:
                t = remaining / seg
                return (a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t)
            remaining -= seg
        return self.points[-1]


def _restamp(rig: Rig, config: SlideConfig) -> None:
    """Back to the stamp force here: lift until below it, then a guarded descent to it."""
    arm, motion, stamp = rig.arm, rig.config.motion, rig.config.stamp
    for _ in range(100):
        if arm.force() < stamp.force_n:
            break
        pose = arm.pose()
        arm.move_to(
            pose.with_z(pose.z + config.lift_step_m), motion.descent_speed, motion.descent_accel
        )
    z_min = rig.config.workspace.z_min
    travel = max(0.0, min(config.regain_travel_m, arm.pose().z - z_min))
    arm.descend_until_force(stamp.force_n, motion.descent_speed, motion.descent_accel, travel)


def slide(
    rig: Rig,
    start: Point,
    yaw: float,
    policy: Policy,
    path: list[Point] | None = None,
    *,
    config: SlideConfig | None = None,
    monitor: Monitor | None = None,
    max_distance_m: float | None = None,
) -> SlideRecord:
    """Press at ``start``, slide under ``policy`` and retract; the rig must be connected.

    ``path``: waypoints after ``start`` for policies that leave the direction to it (``None``
    or empty: the policy must give every step's direction). Hardware faults other than a
    protective stop propagate; a protective stop ends the slide with that reason (the arm stays
    stopped until the operator clears it).
    """
    config = config or SlideConfig()
    arm, truth = rig.arm, rig.capabilities.ground_truth
    cursor = _PathCursor(start, list(path or []))
    has_path = cursor.length > 0
    press = press_at(rig, start[0], start[1], yaw)
    record = SlideRecord(press=press, started_ns=arm.now_ns())
    pad_z = press.pose.z
    here: Point = start
    travelled = 0.0
    band = config.restamp_band
    force_n = rig.config.stamp.force_n
    ws = rig.config.workspace
    try:
        index = 0
        while True:
            frame = rig.tactile.read()
            pose = arm.pose()
            force = arm.force()
            reading = Reading(index, frame, pose, force, arm.now_ns(), travelled)
            if index == 0:
                record.footprint = footprint_m(frame)
            command = policy(reading)
            record.readings.append(
                ReadingLog(
                    index, reading.time_ns, pose.x, pose.y, force, command.state,
                    command.score, command.speed_factor,
                    truth.true_tactile_pose() if truth is not None else None,
                )
            )  # fmt: skip
            if force < config.contact_lost_n:
                record.contact_lost.append(index)
            if command.stop:
                record.stop_reason = "policy"
                break
            if monitor is not None and monitor(reading):
                record.stop_reason = "monitor"
                break
            if index + 1 >= config.max_readings:
                record.stop_reason = "max_readings"
                break
            if (arm.now_ns() - record.started_ns) / 1e9 >= config.timeout_s:
                record.stop_reason = "timeout"
                break
            if max_distance_m is not None and travelled >= max_distance_m - 1e-9:
                record.stop_reason = "max_distance"
                break
            if band is not None and not band[0] * force_n <= force <= band[1] * force_n:
                try:
                    _restamp(rig, config)
                except ContactNotFoundError as err:
                    record.stop_reason, record.stop_detail = "contact_lost", str(err)
                    break
                record.restamps.append(index)
                pad_z = arm.pose().z
            factor = min(1.0, max(0.0, command.speed_factor))
            if factor <= 0.0:
                factor = 1.0  # a zero speed without a stop would never end the slide
            step = config.step_m * factor
            if command.direction is None:
                if not has_path or cursor.done:
                    record.stop_reason = "path_end"
                    break
                target = cursor.advance(step)
            else:
                target = (
                    here[0] + step * math.cos(command.direction),
                    here[1] + step * math.sin(command.direction),
                )
            if not ws.contains(target[0], target[1], pad_z):
                record.stop_reason = "workspace"
                break
            arm.move_to(
                Pose(x=target[0], y=target[1], z=pad_z, yaw=yaw),
                config.speed * factor,
                config.accel,
            )
            travelled += math.dist(here, target)
            here = target
            index += 1
    except ProtectiveStopError as err:
        record.stop_reason, record.stop_detail = "protective_stop", str(err)
    finally:
        record.ended_ns = arm.now_ns()
        with contextlib.suppress(HardwareError):
            rise_to(rig, safe_height(rig))
    return record


# --- what every sliding runner shares ---------------------------------------------------------


@contextlib.contextmanager
def rig_session(rig: Rig) -> Iterator[Rig]:
    """The rig connected for one run; disconnected after it only if it was connected here (an
    evaluation harness may keep one rig connected across trials)."""
    connected_here = not rig.arm.is_connected
    rig.connect()
    try:
        yield rig
    finally:
        if connected_here:
            rig.disconnect()


def scene_of(rig: Rig) -> tuple[str, int]:
    """(preset, seed) of a sim rig's scene; ("real", 0) for a real rig."""
    if rig.config.is_sim:
        scene = rig.config.sim.scene
        return scene.preset, scene.seed
    return "real", 0


def slide_details(record: SlideRecord, setup: TaskSetup) -> dict[str, Any]:
    """What a TaskResult's ``details`` keeps of a slide: per-reading series and the events."""
    states = [r.state for r in record.readings]
    first_candidate = next((i for i, s in enumerate(states) if s == "candidate"), None)
    return {
        "trial": setup.trial,
        "stop_reason": record.stop_reason,
        "stop_detail": record.stop_detail,
        "press_force_n": record.press.force_n,
        "states": states,
        "scores": [None if math.isnan(r.score) else round(r.score, 5) for r in record.readings],
        "forces_n": [round(r.force_n, 3) for r in record.readings],
        "time_ns": [r.time_ns for r in record.readings],
        "first_candidate": first_candidate,
        "contact_lost": record.contact_lost,
        "restamps": record.restamps,
        "footprint_m": list(record.footprint),
        "setup": setup.model_dump(mode="json"),
    }
