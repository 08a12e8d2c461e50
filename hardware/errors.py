"""Typed hardware failures. The collector maps each to a fault state and an operator prompt."""

from schemas.errors import SsvtpError


class HardwareError(SsvtpError):
    """Root of every failure a device reports."""


class NotConnectedError(HardwareError):
    """A device was used before ``connect()`` or after ``disconnect()``."""


class DeviceDisconnectedError(HardwareError):
    """The device went away (USB unplugged, RTDE link lost) and reconnecting failed."""


class SensorTimeoutError(HardwareError):
    """No fresh frame arrived within the configured timeout."""


class ProtectiveStopError(HardwareError):
    """The arm's safety system stopped it; an operator must clear the cause first."""


class WorkspaceLimitError(HardwareError):
    """A command would leave the configured workspace or exceed a speed limit; nothing was sent."""


class ContactNotFoundError(HardwareError):
    """A guarded descent reached its travel limit without reaching the target force."""
