"""One small abstract class per device kind, with a strict connect/disconnect lifecycle.

Implementations live in their own modules and are created by :mod:`hardware.registry` from their
configuration; nothing here knows a concrete backend.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from types import TracebackType
from typing import Self

import numpy as np
import numpy.typing as npt

from hardware.errors import NotConnectedError
from schemas.geometry import Pose

GrayImage = npt.NDArray[np.uint8]  # (H, W)
RGBImage = npt.NDArray[np.uint8]  # (H, W, 3)


@dataclass(frozen=True)
class CameraFrame:
    """A grayscale square crop centred on the optical axis."""

    image: GrayImage
    timestamp_ns: int
    mm_per_px: float
    serial: str = ""
    exposure: float | None = None
    gain: float | None = None


@dataclass(frozen=True)
class TactileFrame:
    """RGB tactile image, 320 rows x 240 columns, as the DIGIT delivers it after its transpose."""

    image: RGBImage
    timestamp_ns: int
    mm_per_px: float
    serial: str = ""


@dataclass(frozen=True)
class ContactReading:
    """Where a guarded descent stopped and the normal force it measured there."""

    pose: Pose
    force_n: float
    timestamp_ns: int
    stopped_ns: int | None = None  # when the arm came to rest at the force (None: unknown)


class Device(ABC):
    """Lifecycle shared by every device: connect, use, disconnect (also as a context manager)."""

    def __init__(self) -> None:
        self._connected = False

    @property
    def is_connected(self) -> bool:
        return self._connected

    def connect(self) -> None:
        if self._connected:
            return
        self._connect()
        self._connected = True

    def disconnect(self) -> None:
        if not self._connected:
            return
        try:
            self._disconnect()
        finally:
            self._connected = False

    def _require_connected(self) -> None:
        if not self._connected:
            raise NotConnectedError(f"{type(self).__name__} is not connected; call connect() first")

    def __enter__(self) -> Self:
        self.connect()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.disconnect()

    @abstractmethod
    def _connect(self) -> None: ...

    @abstractmethod
    def _disconnect(self) -> None: ...


class Arm(Device):
    """An arm whose tool centre point is the tactile sensor's contact centre.

    Every motion blocks until it has ended; a protective stop during it raises
    :class:`~hardware.errors.ProtectiveStopError`. Targets outside the workspace or limits raise
    :class:`~hardware.errors.WorkspaceLimitError` before anything moves.
    """

    @abstractmethod
    def pose(self) -> Pose:
        """The measured tool pose in the workspace frame."""

    @abstractmethod
    def force(self) -> float:
        """The measured normal force on the tool in newtons, pressing positive."""

    @abstractmethod
    def move_to(self, target: Pose, speed: float, accel: float) -> None:
        """A linear move of the tool to ``target`` (yaw included) at the given limits."""

    @abstractmethod
    def descend_until_force(
        self, force_n: float, speed: float, accel: float, max_travel: float
    ) -> ContactReading:
        """Move straight down until the normal force reaches ``force_n``, then stop there.

        The descent slows itself once in contact so the stop lands within the stamp tolerance.
        At most ``max_travel`` metres; a travel that could pass below the workspace floor is
        refused with :class:`~hardware.errors.WorkspaceLimitError` before anything moves, and
        no force within the travel raises :class:`~hardware.errors.ContactNotFoundError`.
        """

    @abstractmethod
    def now_ns(self) -> int:
        """The rig clock: Unix nanoseconds on a real rig, the simulated clock on the sim."""

    @abstractmethod
    def wait(self, seconds: float) -> None:
        """Hold still for ``seconds`` on the rig clock (settling before a reading)."""

    def recover(self) -> None:
        """Clear a protective stop after the operator has removed its cause. Default: nothing."""
        self._require_connected()


class Camera(Device):
    @abstractmethod
    def read(self) -> CameraFrame:
        """The newest frame, exposed after this call began (never a stale buffered one)."""


class TactileSensor(Device):
    @property
    @abstractmethod
    def serial(self) -> str: ...

    @abstractmethod
    def read(self) -> TactileFrame:
        """The newest frame, exposed after this call began (never a stale buffered one)."""

    def read_background(self, n_frames: int = 8) -> TactileFrame:
        """Mean of ``n_frames`` no-contact frames: the round's tactile background."""
        frames = [self.read() for _ in range(n_frames)]
        mean = np.mean([f.image.astype(np.float32) for f in frames], axis=0)
        last = frames[-1]
        return TactileFrame(
            image=np.clip(np.rint(mean), 0, 255).astype(np.uint8),
            timestamp_ns=last.timestamp_ns,
            mm_per_px=last.mm_per_px,
            serial=last.serial,
        )


@dataclass(frozen=True)
class FeatureHit:
    """Ground truth: a feature of the surface that lies under a footprint."""

    object_id: int
    kind: str
    label: str
    overlap: float  # share of the footprint it covers, 0-1


class GroundTruth(ABC):
    """What only a simulator knows; real rigs have none. Used for validation and evaluation."""

    @abstractmethod
    def true_camera_pose(self) -> Pose: ...

    @abstractmethod
    def true_tactile_pose(self) -> Pose: ...

    @abstractmethod
    def features_under(self, pose: Pose, width_m: float, height_m: float) -> list[FeatureHit]:
        """Features inside the rectangle centred on ``pose`` (turned by its yaw)."""

    @abstractmethod
    def surface_height(self, x: float, y: float) -> float:
        """Top of the surface at (x, y), metres."""


class SurfaceResetter(ABC):
    """A rig that can lay out a new surface by itself (the sim's ``--auto-reset``)."""

    @abstractmethod
    def lay_out_new_surface(self, seed: int) -> str:
        """Lay out a new random surface; return a description like an operator would type."""


@dataclass
class Capabilities:
    """Optional parts of a rig beyond the three devices."""

    ground_truth: GroundTruth | None = None
    resetter: SurfaceResetter | None = None
    extras: dict[str, object] = field(default_factory=dict)
