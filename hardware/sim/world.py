"""The simulated world shared by the sim arm, camera, tactile sensor and ground truth.

One :class:`SimWorld` per rig (``context.shared("sim_world", ...)``) holds the surface, a virtual
clock (integer ns), the true TCP pose (= the tactile sensor's contact centre), the round's
nuisances, seeded random streams and the fault injector.

Determinism: the surface comes from (preset, seed); the true mount error from the scene seed;
per-round nuisances and per-frame noise from the round seed. Same config + same call sequence ->
identical images, forces and timestamps.

Fault injection (for tests and drills):
* probabilistic, from ``SimConfig.faults``: ``protective_stop_p`` per guarded descent,
  ``camera_timeout_p`` per camera read, ``tactile_disconnect_p`` per tactile read;
* forced, for deterministic tests: ``world.inject_fault("protective_stop" | "camera_timeout" |
  "tactile_disconnect", count=1)`` makes the next ``count`` relevant calls fail (the next
  ``descend_until_force``, ``SimCamera.read`` or ``SimTactile.read``). Each raises its typed error
  (ProtectiveStopError / SensorTimeoutError / DeviceDisconnectedError). A protective stop holds
  until ``arm.recover()``; a tactile disconnect until ``tactile.connect()`` again.
"""

from __future__ import annotations

import math
import zlib
from collections import Counter
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from hardware.sim.camera import CameraNuisance, render_camera
from hardware.sim.procedural import F32
from hardware.sim.scenes import build_surface
from hardware.sim.surface import Surface
from hardware.sim.tactile import (
    TACTILE_COLS,
    TACTILE_ROWS,
    ContactPatch,
    background,
    render_tactile,
    sample_patch,
    sensor_noise,
)
from schemas.geometry import MountOffset, Pose
from schemas.rig import RigConfig
from schemas.sim import SceneConfig

FAULT_NAMES = ("protective_stop", "camera_timeout", "tactile_disconnect")
SIM_EPOCH_NS = 1_000_000_000  # the sim clock starts at 1 s (0 reads as "no timestamp")
SAFETY_MAX_FORCE_N = 60.0  # the UR5 driver's max_force_n default: above it, protective stop
CAMERA_NOISE_POOL = 384
TACTILE_NOISE_POOL = (480, 360)


@dataclass(frozen=True)
class RoundState:
    """Nuisances fixed for one round (one surface layout)."""

    seed: int
    camera: CameraNuisance
    tactile_drift: npt.NDArray[np.float64]  # (3 channels, [offset, left-right, top-bottom])
    tactile_background: F32  # the round's noiseless no-contact image, RGB float
    camera_noise: F32  # unit normal pool, (CAMERA_NOISE_POOL,)*2
    tactile_noise: F32  # unit-RMS DIGIT-like noise pool, (*TACTILE_NOISE_POOL, 3)


def _u(rng: np.random.Generator, lo_hi: tuple[float, float]) -> float:
    return float(rng.uniform(lo_hi[0], lo_hi[1]))


class SimWorld:
    """Surface + clock + true poses + nuisances + faults; what the sim backends share."""

    def __init__(self, rig: RigConfig, sensor_serial: str | None = None) -> None:
        self.rig = rig
        self.sim = rig.sim
        self.scene: SceneConfig = rig.sim.scene
        self.surface: Surface = build_surface(self.scene)
        self.clock_ns = SIM_EPOCH_NS
        serial = str(sensor_serial or getattr(rig.tactile, "serial", None) or "SIM0001")
        self.sensor_seed = zlib.crc32(serial.encode())
        self.true_mount = self._true_mount(rig.mount, self.scene.seed)
        ws = rig.workspace
        self.tcp = Pose(
            x=(ws.x_min + ws.x_max) / 2, y=(ws.y_min + ws.y_max) / 2,
            z=min(ws.z_max, ws.table_z + 0.05), yaw=0.0,
        )  # fmt: skip
        self.protective_stopped = False
        self._forced: Counter[str] = Counter()
        self._fault_rng = np.random.default_rng([0xFA, self.scene.seed, rig.sim.round_seed])
        self._patch_key: tuple[float, float, float, int] | None = None
        self._patch: ContactPatch | None = None
        self._layout_version = 0
        self.round = self._make_round(rig.sim.round_seed)
        self._frame_rng = np.random.default_rng([0xF4, rig.sim.round_seed])

    # --- construction ---------------------------------------------------------------------

    def _true_mount(self, calibrated: MountOffset, scene_seed: int) -> MountOffset:
        """Calibrated mount plus an error whose size and direction come from the scene seed.

        ``mount_error_m`` bounds the error (a good calibration is within about half a millimetre);
        its size is drawn in [50 %, 100 %] of that bound, so a rig's error is not exactly the
        collector's alignment tolerance.
        """
        rng = np.random.default_rng([0x3A, scene_seed])
        angle = float(rng.uniform(0, 2 * math.pi))
        e = self.sim.nuisance.mount_error_m * float(rng.uniform(0.5, 1.0))
        return MountOffset(
            dx=calibrated.dx + e * math.cos(angle),
            dy=calibrated.dy + e * math.sin(angle),
            dz=calibrated.dz,
        )

    def _make_round(self, seed: int) -> RoundState:
        nz = self.sim.nuisance
        rng = np.random.default_rng([0x40, seed])
        cam = CameraNuisance(
            gain=_u(rng, nz.camera_gain_range),
            offset=_u(rng, nz.camera_offset_range),
            vignetting=_u(rng, nz.camera_vignetting),
            defocus_px=_u(rng, nz.camera_defocus_px),
            noise_sigma=nz.camera_noise_sigma,
        )
        drift = np.zeros((3, 3))
        drift[:, 0] = rng.uniform(-1, 1, 3) * nz.tactile_drift_levels
        drift[:, 1:] = rng.uniform(-0.5, 0.5, (3, 2)) * nz.tactile_drift_levels
        bg = background(self.sensor_seed, drift)
        cam_noise = rng.standard_normal((CAMERA_NOISE_POOL, CAMERA_NOISE_POOL), np.float32)
        tac_noise = sensor_noise(rng, *TACTILE_NOISE_POOL)
        return RoundState(seed, cam, drift, bg, cam_noise, tac_noise)

    def new_round(self, seed: int) -> str:
        """A new surface layout (same preset, this seed) and new nuisances; returns what it is."""
        self.scene = self.scene.model_copy(update={"seed": seed})
        self.surface = build_surface(self.scene)
        self.round = self._make_round(seed)
        self._frame_rng = np.random.default_rng([0xF4, seed])
        self._patch_key = None
        self._patch = None
        self._layout_version += 1
        return self.surface.description

    # --- clock ----------------------------------------------------------------------------

    def now_ns(self) -> int:
        return self.clock_ns

    def advance(self, seconds: float) -> None:
        self.clock_ns += max(0, round(seconds * 1e9))

    # --- faults ---------------------------------------------------------------------------

    def inject_fault(self, name: str, count: int = 1) -> None:
        """Make the next ``count`` relevant calls fail with this fault (see module docstring)."""
        if name not in FAULT_NAMES:
            raise ValueError(f"unknown fault {name!r}; known: {', '.join(FAULT_NAMES)}")
        self._forced[name] += count

    def fault_fires(self, name: str) -> bool:
        """Whether this call fails: a forced fault first, else the configured probability."""
        if self._forced[name] > 0:
            self._forced[name] -= 1
            return True
        p = float(getattr(self.sim.faults, f"{name}_p"))
        return p > 0 and bool(self._fault_rng.random() < p)

    # --- geometry -------------------------------------------------------------------------

    def true_camera_pose(self, tcp: Pose | None = None) -> Pose:
        return self.true_mount.camera_pose_for_tactile(tcp or self.tcp)

    def might_touch(self, z: float) -> bool:
        """Cheap test: is the pad low enough that anything on the table could reach it?"""
        return z < self.rig.workspace.table_z + self.rig.workspace.max_feature_height + 0.001

    def contact_patch(self, x: float, y: float, yaw: float) -> ContactPatch:
        """The surface under the pad at (x, y, yaw), cached for repeated force queries."""
        key = (round(x, 9), round(y, 9), round(yaw, 9), self._layout_version)
        if key != self._patch_key or self._patch is None:
            self._patch = sample_patch(self.surface, x, y, yaw)
            table_z = np.float32(self.rig.workspace.table_z)
            if table_z != 0:  # surface heights are above the table; poses are workspace z
                self._patch.height += table_z
            self._patch_key = key
        return self._patch

    def contact_force(self, pose: Pose) -> float:
        """Noise-free normal force (N) with the pad at ``pose``."""
        if not self.might_touch(pose.z):
            return 0.0
        return self.contact_patch(pose.x, pose.y, pose.yaw).force_at(pose.z)

    def pad_height_for_force(self, x: float, y: float, yaw: float, force_n: float) -> float:
        return self.contact_patch(x, y, yaw).solve_height(force_n)

    # --- rendering ------------------------------------------------------------------------

    def _noise_window(self, pool: F32, rows: int, cols: int) -> F32:
        r0 = int(self._frame_rng.integers(0, pool.shape[0] - rows + 1))
        c0 = int(self._frame_rng.integers(0, pool.shape[1] - cols + 1))
        out: F32 = pool[r0 : r0 + rows, c0 : c0 + cols]
        return out

    def render_camera(self, camera_pose: Pose | None = None) -> npt.NDArray[np.uint8]:
        """The camera frame at the true camera pose (or the given one), with this round's look."""
        pose = camera_pose or self.true_camera_pose()
        noise = self._noise_window(self.round.camera_noise, 256, 256)
        return render_camera(self.surface, pose.x, pose.y, pose.yaw, self.round.camera, noise)

    def render_tactile(self, tcp: Pose | None = None) -> tuple[npt.NDArray[np.uint8], float]:
        """The tactile frame with the pad at the TCP (or the given pose), and the force there."""
        pose = tcp or self.tcp
        noise = self._noise_window(self.round.tactile_noise, TACTILE_ROWS, TACTILE_COLS)
        sigma = self.sim.nuisance.tactile_noise_sigma
        if not self.might_touch(pose.z):
            img = np.clip(self.round.tactile_background + noise * np.float32(sigma) + 0.5, 0, 255)
            return img.astype(np.uint8), 0.0
        patch = self.contact_patch(pose.x, pose.y, pose.yaw)
        return render_tactile(patch, pose.z, self.round.tactile_background, noise, sigma)
