"""The task package's exception root: user-facing problems become one line on the CLI."""

from __future__ import annotations

from schemas.errors import SsvtpError


class TaskError(SsvtpError):
    """A task that cannot run as asked (unknown scene, a checkpoint without a rotation net...)."""
