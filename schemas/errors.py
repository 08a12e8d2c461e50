"""The project's exception root.

Every error we raise on purpose derives from :class:`SsvtpError`, so the CLI can turn it into a
one-line message instead of a traceback.
"""


class SsvtpError(Exception):
    """Root of every error raised by the SSVTP rig on purpose."""


class ConfigError(SsvtpError):
    """A configuration value is missing or invalid; the message says which and why."""


class StorageError(SsvtpError):
    """A directory the software must write to cannot be written; the message says which."""
