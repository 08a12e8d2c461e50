"""Backends registered by name; each factory is imported only when its backend is chosen.

The table maps a backend name (the ``type`` field of its config) to ``"module:function"``, so
choosing the sim never imports ur_rtde and choosing the UR5 never imports the renderer.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any, Self, TypeVar

from hardware.base import Arm, Camera, Capabilities, TactileSensor
from hardware.errors import HardwareError
from schemas.errors import ConfigError
from schemas.rig import RigConfig

T = TypeVar("T")

ARM_BACKENDS: dict[str, str] = {
    "sim": "hardware.sim.backends:make_sim_arm",
    "ur5": "hardware.ur5:make_ur5_arm",
}
CAMERA_BACKENDS: dict[str, str] = {
    "sim": "hardware.sim.backends:make_sim_camera",
    "webcam": "hardware.webcam:make_webcam",
}
TACTILE_BACKENDS: dict[str, str] = {
    "sim": "hardware.sim.backends:make_sim_tactile",
    "digit": "hardware.digit:make_digit",
}
CAPABILITY_PROVIDERS: dict[str, str] = {
    "sim": "hardware.sim.backends:sim_capabilities",
}


@dataclass
class RigContext:
    """What factories of one rig share: its configuration and objects built once (the sim world)."""

    config: RigConfig
    _shared: dict[str, Any] = field(default_factory=dict)

    def shared(self, key: str, build: Callable[[], T]) -> T:
        if key not in self._shared:
            self._shared[key] = build()
        value: T = self._shared[key]
        return value


def _load(table: dict[str, str], kind: str, name: str) -> Callable[..., Any]:
    target = table.get(name)
    if target is None:
        known = ", ".join(sorted(table))
        raise ConfigError(f"unknown {kind} backend {name!r}; known backends: {known}")
    module_name, _, attr = target.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as err:  # a vendor library that is not installed
        raise HardwareError(
            f"the {kind} backend {name!r} needs a library that is not installed: {err}"
        ) from err
    factory: Callable[..., Any] = getattr(module, attr)
    return factory


@dataclass
class Rig:
    """The three devices of one rig, plus what only some rigs have (ground truth, self-reset)."""

    config: RigConfig
    arm: Arm
    camera: Camera
    tactile: TactileSensor
    capabilities: Capabilities

    def connect(self) -> None:
        connected: list[Arm | Camera | TactileSensor] = []
        try:
            for device in (self.arm, self.camera, self.tactile):
                device.connect()
                connected.append(device)
        except BaseException:
            for device in reversed(connected):
                device.disconnect()
            raise

    def disconnect(self) -> None:
        errors: list[BaseException] = []
        for device in (self.tactile, self.camera, self.arm):
            try:
                device.disconnect()
            except Exception as err:  # keep disconnecting the others
                errors.append(err)
        if errors:
            raise errors[0]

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


def make_rig(config: RigConfig) -> Rig:
    """Build (not connect) the rig the configuration describes."""
    context = RigContext(config)
    arm: Arm = _load(ARM_BACKENDS, "arm", config.arm.type)(config.arm, context)
    camera: Camera = _load(CAMERA_BACKENDS, "camera", config.camera.type)(config.camera, context)
    tactile: TactileSensor = _load(TACTILE_BACKENDS, "tactile", config.tactile.type)(
        config.tactile, context
    )
    capabilities = Capabilities()
    provider_name = config.arm.type
    if provider_name in CAPABILITY_PROVIDERS:
        capabilities = _load(CAPABILITY_PROVIDERS, "capability", provider_name)(context)
    return Rig(config, arm, camera, tactile, capabilities)
