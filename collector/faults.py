"""What each fault means to the operator: a code, a title and the steps that clear it."""

from __future__ import annotations

from dataclasses import dataclass

from hardware.errors import (
    ContactNotFoundError,
    DeviceDisconnectedError,
    HardwareError,
    NotConnectedError,
    ProtectiveStopError,
    SensorTimeoutError,
    WorkspaceLimitError,
)


@dataclass(frozen=True)
class FaultAdvice:
    code: str
    title: str
    steps: tuple[str, ...]


DISK_LOW = FaultAdvice(
    "disk_low",
    "The disk is nearly full",
    (
        "Collection stopped before the disk filled up; every acknowledged sample is safe.",
        "Free space on the disk holding the data directory (move finished shards elsewhere).",
        "Confirm to check the free space again and resume.",
    ),
)

SHARD_DAMAGED = FaultAdvice(
    "shard_damaged",
    "A shard on disk is damaged",
    (
        "The damaged file was moved, unchanged, to DATA_DIR/shards/quarantine/ (nothing was "
        "deleted); every sample that could still be read from it is back in the shard folder.",
        "Damage that a crash cannot explain points at the disk: check it (dmesg, smartctl).",
        "Confirm to go on collecting; grid points whose samples were lost are collected again.",
    ),
)

REPEATED_SKIPS = FaultAdvice(
    "repeated_skips",
    "Point after point fails its checks",
    (
        "Several grid points in a row gave no valid pair (see the event log for why).",
        "Check the stamp force reading, the table height and the camera-to-tactile calibration.",
        "Confirm to go on with the next points.",
    ),
)

_ADVICE: tuple[tuple[type[HardwareError], FaultAdvice], ...] = (
    (
        ProtectiveStopError,
        FaultAdvice(
            "protective_stop",
            "The arm made a protective stop",
            (
                "Look at the robot and the surface: find what it hit or why it stopped.",
                "Remove the cause (a fallen object, a fold caught under the sensor).",
                "Confirm here: the stop is released and the point is tried again.",
            ),
        ),
    ),
    (
        SensorTimeoutError,
        FaultAdvice(
            "sensor_timeout",
            "A sensor stopped delivering frames",
            (
                "Check the camera and tactile sensor cables and their USB connections.",
                "Check that nothing covers the camera or the sensor.",
                "Confirm to reconnect the devices and try the point again.",
            ),
        ),
    ),
    (
        DeviceDisconnectedError,
        FaultAdvice(
            "device_disconnected",
            "A device disconnected",
            (
                "Reconnect the device that went away (USB cable, robot network cable).",
                "Confirm to reconnect and try the point again.",
            ),
        ),
    ),
    (
        NotConnectedError,
        FaultAdvice(
            "device_disconnected",
            "A device is not connected",
            ("Check every device's cable and power.", "Confirm to reconnect and go on."),
        ),
    ),
    (
        ContactNotFoundError,
        FaultAdvice(
            "no_contact",
            "The tactile sensor found no surface",
            (
                "Check that the surface lies inside the workspace and the table height is right.",
                "Confirm to try the point again.",
            ),
        ),
    ),
    (
        WorkspaceLimitError,
        FaultAdvice(
            "workspace_limit",
            "A move would leave the workspace",
            (
                "Check the workspace bounds and the grid region in the configuration.",
                "Confirm to try again (restart with a corrected configuration if it repeats).",
            ),
        ),
    ),
)


def advice_for(error: HardwareError) -> FaultAdvice:
    for error_type, advice in _ADVICE:
        if isinstance(error, error_type):
            return advice
    return FaultAdvice(
        "hardware_error",
        "A hardware error stopped collection",
        ("Check the robot and both sensors.", "Confirm to reconnect and go on."),
    )
