"""The sim backends: a kinematic UR5 stand-in, a camera and a DIGIT over one :class:`SimWorld`.

The factories match :mod:`hardware.registry`; all devices of a rig share the world built once by
``context.shared("sim_world", ...)``. Tests reach it through
``rig.capabilities.extras["sim_world"]`` (or ``sim_world(context)``) to force faults with
``world.inject_fault(...)`` (see :mod:`hardware.sim.world`).

Arm behaviour:
* ``move_to``: workspace and speed/acceleration limits are checked before anything moves
  (WorkspaceLimitError); the move takes the trapezoid's duration on the sim clock; a move that
  would press harder than ``SAFETY_MAX_FORCE_N`` stops where it reaches it with a
  ProtectiveStopError. A lateral move while pressed keeps the pad height: sliding at constant
  depth, the force follows the surface.
* ``descend_until_force``: straight down at ``speed``; the force is polled every 8 ms (125 Hz,
  as over RTDE on a CB3). In contact, the controller slows so that each period's step is at most
  the Newton step to the target force from the measured stiffness (a force-mode servo), so it
  stops within tolerance (< 1 N) of the target. ContactNotFoundError past ``max_travel``.
* force readings carry 0.05 N of sensor noise; poses are exact.

With a controller latency (``SimArmConfig.latency``, :class:`~hardware.sim.timing.
ControllerLatency`: ``cb3`` by default) the arm costs what a UR5 behind ur_rtde and
:mod:`hardware.ur5` costs: every move pays the command round trip, the start of motion and the
arrival check; the guarded descent pays the zeroing command, runs the driver's law (fast until
the force reaches ``CREEP_START_FRACTION`` of the target, then :func:`hardware.ur5.
approach_speed`, or the constant creep it replaced) on force readings ``reaction_periods``
old, stops when the lagged force reaches the target, and averages the force at rest as the
driver does. The ideal servo above is ``latency = "none"``.
"""

from __future__ import annotations

import math

import numpy as np

from hardware.base import (
    Arm,
    Camera,
    CameraFrame,
    Capabilities,
    ContactReading,
    FeatureHit,
    GroundTruth,
    SurfaceResetter,
    TactileFrame,
    TactileSensor,
)
from hardware.errors import (
    ContactNotFoundError,
    DeviceDisconnectedError,
    ProtectiveStopError,
    SensorTimeoutError,
    WorkspaceLimitError,
)
from hardware.registry import RigContext
from hardware.sim.camera import CAMERA_MM_PER_PX
from hardware.sim.tactile import TACTILE_MM_PER_PX, ContactPatch
from hardware.sim.timing import (
    LATENCIES,
    UR5_MAX_TOOL_ACCEL,
    UR5_MAX_TOOL_SPEED,
    move_duration,
    pace,
)
from hardware.sim.world import SAFETY_MAX_FORCE_N, SimWorld
from hardware.ur5 import (
    CREEP_SPEED_FRACTION,
    CREEP_START_FRACTION,
    MIN_CREEP_SPEED,
    SLOPE_WINDOW,
    approach_speed,
)
from schemas.geometry import Pose
from schemas.hardware import SimArmConfig, SimCameraConfig, SimTactileConfig

CONTROL_PERIOD_S = 1.0 / 125.0
FORCE_NOISE_N = 0.05
FORCE_STOP_MARGIN_N = 0.25  # the servo stops once within this of the target (from below)
CAMERA_FRAME_S = 1.0 / 30.0
TACTILE_FRAME_S = 1.0 / 60.0
CAMERA_TIMEOUT_S = 1.0


def sim_world(context: RigContext) -> SimWorld:
    """The one world of this rig."""
    return context.shared("sim_world", lambda: SimWorld(context.config))


class SimArm(Arm):
    def __init__(self, config: SimArmConfig, world: SimWorld) -> None:
        super().__init__()
        self.config = config
        self.world = world
        self.latency = LATENCIES[config.latency]
        self._noise = np.random.default_rng([0xA2, world.scene.seed])

    def _connect(self) -> None:
        pass

    def _disconnect(self) -> None:
        pass

    def _require_ready(self) -> None:
        self._require_connected()
        if self.world.protective_stopped:
            raise ProtectiveStopError("the arm is in protective stop; clear it with recover()")

    def _elapse(self, seconds: float) -> None:
        self.world.advance(seconds)
        pace(seconds, self.config.realtime)

    def pose(self) -> Pose:
        self._require_connected()
        return self.world.tcp

    def force(self) -> float:
        self._require_connected()
        f = self.world.contact_force(self.world.tcp)
        return max(0.0, f + float(self._noise.normal(0.0, FORCE_NOISE_N))) if f > 0 else 0.0

    def now_ns(self) -> int:
        return self.world.now_ns()

    def wait(self, seconds: float) -> None:
        self._require_connected()
        self._elapse(max(0.0, seconds))

    def recover(self) -> None:
        self._require_connected()
        self.world.protective_stopped = False

    def _check_limits(self, target: Pose, speed: float, accel: float) -> None:
        ws = self.world.rig.workspace
        if not ws.contains(target.x, target.y, target.z):
            raise WorkspaceLimitError(
                f"target ({target.x:.4f}, {target.y:.4f}, {target.z:.4f}) m is outside the "
                f"workspace x[{ws.x_min}, {ws.x_max}] y[{ws.y_min}, {ws.y_max}] "
                f"z[{ws.z_min}, {ws.z_max}]"
            )
        if not 0 < speed <= UR5_MAX_TOOL_SPEED:
            raise WorkspaceLimitError(
                f"speed {speed} m/s is outside (0, {UR5_MAX_TOOL_SPEED}] (UR5 tool speed limit)"
            )
        if not 0 < accel <= UR5_MAX_TOOL_ACCEL:
            raise WorkspaceLimitError(f"acceleration {accel} m/s^2 is outside (0, 5]")

    def move_to(self, target: Pose, speed: float, accel: float) -> None:
        self._require_ready()
        self._check_limits(target, speed, accel)
        start = self.world.tcp
        duration = move_duration(
            target.x - start.x, target.y - start.y, target.z - start.z, target.yaw - start.yaw,
            speed, accel, self.world.rig.motion.max_yaw_rate,
        ) + self.latency.move_overhead_s  # fmt: skip
        f_end = self.world.contact_force(target)
        if f_end > SAFETY_MAX_FORCE_N:
            # stop where the force reaches the safety limit (bisection along the path)
            lo, hi = 0.0, 1.0
            for _ in range(20):
                mid = 0.5 * (lo + hi)
                if self.world.contact_force(_lerp(start, target, mid)) > SAFETY_MAX_FORCE_N:
                    hi = mid
                else:
                    lo = mid
            self.world.tcp = _lerp(start, target, hi)
            self._elapse(duration * hi)
            self.world.protective_stopped = True
            raise ProtectiveStopError(
                f"force {self.world.contact_force(self.world.tcp):.1f} N exceeded the safety "
                f"limit {SAFETY_MAX_FORCE_N} N during a move"
            )
        self.world.tcp = target
        self._elapse(duration)

    def descend_until_force(
        self, force_n: float, speed: float, accel: float, max_travel: float
    ) -> ContactReading:
        self._require_ready()
        start = self.world.tcp
        bottom = start.with_z(start.z - max_travel)
        ws = self.world.rig.workspace
        if bottom.z < ws.z_min - 1e-9:  # as the UR5 driver: refuse, never clamp silently
            raise WorkspaceLimitError(
                f"guarded descent could reach z={bottom.z:.4f}, below z_min={ws.z_min}"
            )
        self._check_limits(bottom.with_z(max(bottom.z, ws.z_min)), speed, accel)
        if force_n >= SAFETY_MAX_FORCE_N:
            raise WorkspaceLimitError(f"target force {force_n} N >= safety limit")
        if self.world.fault_fires("protective_stop"):
            self.world.protective_stopped = True
            self._elapse(0.1)
            raise ProtectiveStopError("protective stop during guarded descent (injected)")
        z_floor = max(bottom.z, ws.z_min)
        if self.latency.name != "none":
            return self._descend_with_latency(start, force_n, speed, accel, max_travel, z_floor)
        z, v, t = start.z, 0.0, 0.0
        f = 0.0
        touch_z = -math.inf  # the highest point under the pad, once it is near
        # The servo loop runs on a 2x2-subsampled patch (4x fewer sums per control period);
        # the stop is then refined on the full patch, so the reading is the full model's.
        coarse: ContactPatch | None = None
        while True:
            if coarse is None and self.world.might_touch(z):
                coarse = self.world.contact_patch(start.x, start.y, start.yaw).subsampled(2)
                touch_z = coarse.top
            if coarse is not None and z < touch_z:  # skip the sums while nothing can press
                f, k = coarse.force_slope(z)
            else:
                f, k = 0.0, 0.0
            if f >= force_n - FORCE_STOP_MARGIN_N:
                break
            if z <= z_floor + 1e-12:
                self.world.tcp = start.with_z(z)
                self._elapse(t)
                raise ContactNotFoundError(
                    f"no {force_n} N within {max_travel * 1000:.1f} mm of descent "
                    f"(force {f:.2f} N at the bottom)"
                )
            v = min(speed, v + accel * CONTROL_PERIOD_S)
            step = v * CONTROL_PERIOD_S
            if f > 0 and k > 0:
                step = min(step, (force_n - f) / k)
            z = max(z - step, z_floor)
            t += CONTROL_PERIOD_S
            if t > 60.0:  # pragma: no cover - cannot happen with positive steps
                break
        z, f = self._refine_stop(start, z, z_floor, force_n - FORCE_STOP_MARGIN_N / 2)
        self.world.tcp = start.with_z(z)
        self._elapse(t + CONTROL_PERIOD_S)
        if f > SAFETY_MAX_FORCE_N:  # pragma: no cover - force_n < limit and servo steps
            self.world.protective_stopped = True
            raise ProtectiveStopError(f"force {f:.1f} N exceeded the safety limit")
        measured = max(0.0, f + float(self._noise.normal(0.0, FORCE_NOISE_N)))
        return ContactReading(pose=self.world.tcp, force_n=measured, timestamp_ns=self.now_ns())

    def _descend_with_latency(
        self, start: Pose, force_n: float, speed: float, accel: float, max_travel: float,
        z_floor: float,
    ) -> ContactReading:  # fmt: skip
        """The driver's guarded descent on a controller with latency (module doc)."""
        lat = self.latency
        period = lat.period_s
        t = lat.command_s + period  # zeroFtSensor, then the driver waits one period
        delay = lat.reaction_periods
        patch: ContactPatch | None = None
        forces: list[float] = []  # force at the start of each period, true
        slopes: list[float] = []  # and its slope (N/m)
        z, v, commanded = start.z, 0.0, speed
        stiffness = 0.0
        creeping, creep_from = False, 0
        while True:
            if patch is None and self.world.might_touch(z):
                # the loop runs on the 2x2-subsampled patch, as the ideal servo does; the
                # reading at the stop is the full patch's
                patch = self.world.contact_patch(start.x, start.y, start.yaw).subsampled(2)
            f, k = patch.force_slope(z) if patch is not None and z < patch.top else (0.0, 0.0)
            if f > SAFETY_MAX_FORCE_N:
                self.world.tcp = start.with_z(z)
                self._elapse(t)
                self.world.protective_stopped = True
                raise ProtectiveStopError(f"force {f:.1f} N exceeded the safety limit")
            forces.append(f)
            slopes.append(k)
            seen = forces[-1 - delay] if len(forces) > delay else 0.0  # what the driver sees now
            before = forces[-2 - delay] if len(forces) > delay + 1 else 0.0
            # the driver predicts the force its command will meet `2 * delay` periods on from
            # the last rise it saw, for the switch and for the stop (after the creep's first
            # readings, which still show the fast rise)
            predicted = seen + max(0.0, seen - before) * 2 * delay
            settled = creeping and len(forces) - creep_from > delay + SLOPE_WINDOW
            if (predicted if settled else seen) >= force_n - FORCE_STOP_MARGIN_N:
                break
            if not creeping and predicted >= CREEP_START_FRACTION * force_n:
                creeping, creep_from = True, len(forces)
                stiffness = k  # the sim knows it; the driver measures it on the way in
            if creeping and len(slopes) > delay:
                # the driver keeps its stiffness estimate up to date from what it has seen, so
                # a harder layer under the cloth slows the approach in time
                stiffness = max(stiffness, slopes[-1 - delay])
            if creeping:
                if self.config.descent_law == "proportional":
                    commanded = approach_speed(stiffness, force_n - seen, speed, period)
                else:  # the constant creep: at most 0.3 N of rise per period
                    fastest = speed * CREEP_SPEED_FRACTION
                    wanted = 0.3 / (stiffness * period) if stiffness > 0 else fastest
                    commanded = max(MIN_CREEP_SPEED, min(fastest, wanted))
            # a speed command acts after the delay; the sim applies it at once to the speed the
            # loop saw `delay` periods ago, i.e. the arm keeps moving on the older command
            v = min(commanded, v + accel * period) if v < commanded else commanded
            z = max(z - v * period, z_floor)
            t += period
            if z <= z_floor + 1e-12 and f < force_n - FORCE_STOP_MARGIN_N:
                self.world.tcp = start.with_z(z)
                self._elapse(t)
                raise ContactNotFoundError(
                    f"no {force_n} N within {max_travel * 1000:.1f} mm of descent "
                    f"(force {f:.2f} N at the bottom)"
                )
            if t > 60.0:  # pragma: no cover - cannot happen with positive speeds
                break
        # speedStop acts after the delay: the arm goes on for `delay` periods at its speed
        z = max(z - v * period * delay, z_floor)
        self.world.tcp = start.with_z(z)
        self._elapse(t + period * delay)
        stopped_ns = self.now_ns()
        self._elapse(lat.settle_periods * period)  # the driver averages the force at rest
        full = self.world.contact_patch(start.x, start.y, start.yaw)
        f, _ = full.force_slope(z)
        if f > SAFETY_MAX_FORCE_N:
            self.world.protective_stopped = True
            raise ProtectiveStopError(f"force {f:.1f} N exceeded the safety limit")
        measured = max(0.0, f + float(self._noise.normal(0.0, FORCE_NOISE_N)))
        return ContactReading(
            pose=self.world.tcp, force_n=measured, timestamp_ns=self.now_ns(),
            stopped_ns=stopped_ns,
        )  # fmt: skip

    def _refine_stop(
        self, start: Pose, z: float, z_floor: float, target_n: float
    ) -> tuple[float, float]:
        """Newton steps on the full patch from where the coarse servo stopped."""
        patch = self.world.contact_patch(start.x, start.y, start.yaw)
        f, k = patch.force_slope(z)
        for _ in range(4):
            if abs(f - target_n) <= FORCE_STOP_MARGIN_N / 2 or k <= 0:
                break
            z = max(z + (f - target_n) / k, z_floor)  # force grows as z falls
            f, k = patch.force_slope(z)
        return z, f


def _lerp(a: Pose, b: Pose, t: float) -> Pose:
    dyaw = (b.yaw - a.yaw + math.pi) % (2 * math.pi) - math.pi
    return Pose(
        x=a.x + (b.x - a.x) * t, y=a.y + (b.y - a.y) * t, z=a.z + (b.z - a.z) * t,
        yaw=a.yaw + dyaw * t,
    )  # fmt: skip


class SimCamera(Camera):
    """The close-up camera: renders at the true camera pose (calibrated mount + error)."""

    def __init__(self, config: SimCameraConfig, world: SimWorld) -> None:
        super().__init__()
        self.config = config
        self.world = world

    def _connect(self) -> None:
        pass

    def _disconnect(self) -> None:
        pass

    def read(self) -> CameraFrame:
        self._require_connected()
        if self.world.fault_fires("camera_timeout"):
            self.world.advance(CAMERA_TIMEOUT_S)
            raise SensorTimeoutError(f"no camera frame within {CAMERA_TIMEOUT_S} s (injected)")
        # the frame is exposed after this call began, at the current state
        self.world.advance(CAMERA_FRAME_S)
        image = self.world.render_camera()
        return CameraFrame(
            image=image, timestamp_ns=self.world.now_ns(), mm_per_px=CAMERA_MM_PER_PX,
            serial="SIMCAM0001", gain=self.world.round.camera.gain,
        )  # fmt: skip


class SimTactile(TactileSensor):
    """The simulated DIGIT: renders the contact at the TCP (the pad's height is the TCP z)."""

    def __init__(self, config: SimTactileConfig, world: SimWorld) -> None:
        super().__init__()
        self.config = config
        self.world = world

    @property
    def serial(self) -> str:
        return self.config.serial

    def _connect(self) -> None:
        pass

    def _disconnect(self) -> None:
        pass

    def read(self) -> TactileFrame:
        self._require_connected()
        if self.world.fault_fires("tactile_disconnect"):
            self._connected = False  # the USB device went away; connect() again brings it back
            raise DeviceDisconnectedError(f"DIGIT {self.serial} disconnected (injected)")
        self.world.advance(TACTILE_FRAME_S)
        image, _ = self.world.render_tactile()
        return TactileFrame(
            image=image, timestamp_ns=self.world.now_ns(), mm_per_px=TACTILE_MM_PER_PX,
            serial=self.serial,
        )  # fmt: skip


class SimGroundTruth(GroundTruth):
    def __init__(self, world: SimWorld) -> None:
        self.world = world

    def true_camera_pose(self) -> Pose:
        return self.world.true_camera_pose()

    def true_tactile_pose(self) -> Pose:
        return self.world.tcp

    def features_under(self, pose: Pose, width_m: float, height_m: float) -> list[FeatureHit]:
        """Features in the rectangle (width along tool x, height along tool y), by coverage.

        The footprint is sampled on a 24 x 24 grid; ``overlap`` is the share of samples inside
        the feature's region. Hidden features (the nut) are included: ground truth is complete.
        """
        n = 24
        g = (np.arange(n, dtype=np.float32) + np.float32(0.5)) / np.float32(n) - np.float32(0.5)
        u = np.repeat(g[None, :], n, 0).ravel() * np.float32(width_m)
        v = np.repeat(g[:, None], n, 1).ravel() * np.float32(height_m)
        c, s = np.float32(math.cos(pose.yaw)), np.float32(math.sin(pose.yaw))
        x = np.float32(pose.x) + c * u - s * v
        y = np.float32(pose.y) + s * u + c * v
        hits: list[FeatureHit] = []
        for feat in self.world.surface.features:
            share = float(feat.contains(x, y).mean())
            if share > 0:
                hits.append(FeatureHit(feat.id, feat.kind, feat.label, share))
        return hits

    def surface_height(self, x: float, y: float) -> float:
        return self.world.surface.height_at(x, y) + self.world.rig.workspace.table_z


class SimResetter(SurfaceResetter):
    def __init__(self, world: SimWorld) -> None:
        self.world = world

    def lay_out_new_surface(self, seed: int) -> str:
        return self.world.new_round(seed)


def make_sim_arm(config: SimArmConfig, context: RigContext) -> SimArm:
    return SimArm(config, sim_world(context))


def make_sim_camera(config: SimCameraConfig, context: RigContext) -> SimCamera:
    return SimCamera(config, sim_world(context))


def make_sim_tactile(config: SimTactileConfig, context: RigContext) -> SimTactile:
    return SimTactile(config, sim_world(context))


def sim_capabilities(context: RigContext) -> Capabilities:
    world = sim_world(context)
    return Capabilities(
        ground_truth=SimGroundTruth(world),
        resetter=SimResetter(world),
        extras={"sim_world": world},
    )
