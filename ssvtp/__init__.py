"""The ``ssvtp`` command line: one console script, with a subcommand per job."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("ssvtp")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"
