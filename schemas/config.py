"""Loading configuration from a TOML file, ``SSVTP_...`` environment variables and flags.

Precedence, lowest first: model defaults, the TOML file, the environment, explicit overrides
(command-line flags). Environment names nest with double underscores:
``SSVTP_RIG__STAMP__FORCE_N=25`` sets ``rig.stamp.force_n``. Values are read as JSON when they
parse as JSON (numbers, booleans, lists), else as plain strings.

A file may start from another one: a top-level ``extends = "base.toml"`` (relative to the
file) reads the base first and lays the file's own settings over it, table by table, so a
variant of a recipe holds only what it changes. Bases may extend bases; a loop is refused.

The configuration models are strict (``auto_reset = "yes"`` is refused, not read as true), and
:func:`validate_config` checks them in pydantic's JSON mode, so a TOML array fills a tuple and a
string fills a path, as JSON has neither.
"""

from __future__ import annotations

import json
import os
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from schemas.collector import CollectorConfig
from schemas.errors import ConfigError
from schemas.rig import RigConfig
from schemas.training import TrainingConfig

ENV_PREFIX = "SSVTP_"
EXTENDS_KEY = "extends"  # top-level key: the file this one is laid over
M = TypeVar("M", bound=BaseModel)


def describe_validation_error(err: ValidationError, source: str = "configuration") -> str:
    """One line: each problem as where it is, what is wrong and the value that was given."""
    found = []
    for problem in err.errors():
        where = ".".join(str(part) for part in problem["loc"]) or "(top level)"
        message = problem["msg"]
        given = problem.get("input")
        if problem["type"] == "missing":
            found.append(f"{where} is required but was not given")
        elif problem["type"] == "extra_forbidden":
            found.append(f"{where} is not a known setting (check the spelling)")
        elif problem["type"] in ("model_type", "model_attributes_type", "dict_type"):
            found.append(f"{where} must be a table of settings ([{where}]), not {given!r}")
        else:
            found.append(f"{where}: {message} (got {given!r})")
    return f"invalid {source}: " + "; ".join(found)


def validate_config(model: type[M], data: Mapping[str, Any]) -> M:
    """``model`` from plain data (TOML, environment, JSON), strictly; raises ValidationError."""
    return model.model_validate_json(json.dumps(data, default=str))


def _deep_merge(base: dict[str, Any], extra: Mapping[str, Any]) -> dict[str, Any]:
    merged = dict(base)
    for key, value in extra.items():
        if isinstance(value, Mapping) and isinstance(merged.get(key), dict):
            merged[key] = _deep_merge(merged[key], value)
        elif isinstance(value, Mapping) and key in merged:
            continue  # a table over a plain value: keep the value, so validation names it
        else:
            merged[key] = value
    return merged


def _parse_env_value(raw: str) -> Any:
    try:
        return json.loads(raw)
    except json.JSONDecodeError:
        return raw


def env_overrides(environ: Mapping[str, str], prefix: str = ENV_PREFIX) -> dict[str, Any]:
    """Nested settings from ``SSVTP_A__B=value`` variables."""
    tree: dict[str, Any] = {}
    for name, raw in environ.items():
        if not name.startswith(prefix) or name == prefix:
            continue
        path = [part.lower() for part in name[len(prefix) :].split("__") if part]
        node = tree
        for part in path[:-1]:
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise ConfigError(f"environment variable {name} conflicts with another one")
            node = child
        node[path[-1]] = _parse_env_value(raw)
    return tree


def overlay(base: Mapping[str, Any], top: Mapping[str, Any]) -> dict[str, Any]:
    """``top`` laid over ``base``: tables merge key by key, anything else in ``top`` replaces."""
    merged = dict(base)
    for key, value in top.items():
        below = merged.get(key)
        if isinstance(value, Mapping) and isinstance(below, Mapping):
            merged[key] = overlay(below, value)
        else:
            merged[key] = value
    return merged


def read_toml(path: Path) -> dict[str, Any]:
    """The file's settings, laid over those of the file it ``extends`` (if any)."""
    return _read_layered(path, ())


def _read_layered(path: Path, chain: tuple[Path, ...]) -> dict[str, Any]:
    data = _read_one_toml(path)
    base = data.pop(EXTENDS_KEY, None)
    if base is None:
        return data
    if not isinstance(base, str) or not base:
        raise ConfigError(
            f"configuration file {path}: {EXTENDS_KEY} must name a TOML file, got {base!r}"
        )
    base_path = path.parent / base
    here = (*chain, path.resolve())
    if base_path.resolve() in here:
        loop = " -> ".join(str(p) for p in (*here, base_path.resolve()))
        raise ConfigError(f"configuration files extend one another in a loop: {loop}")
    if not base_path.is_file():
        raise ConfigError(
            f"configuration file {path} extends {base!r}, but {base_path} does not exist"
        )
    return overlay(_read_layered(base_path, here), data)


def _read_one_toml(path: Path) -> dict[str, Any]:
    try:
        with path.open("rb") as stream:
            return tomllib.load(stream)
    except FileNotFoundError:
        raise ConfigError(f"configuration file {path} does not exist") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"configuration file {path} is not valid TOML: {err}") from None
    except UnicodeDecodeError as err:
        raise ConfigError(
            f"configuration file {path} is not UTF-8 text (TOML must be): byte "
            f"{err.object[err.start]:#04x} at position {err.start}"
        ) from None
    except OSError as err:
        raise ConfigError(f"cannot read the configuration file {path}: {err.strerror}") from None


def load_config(
    model: type[M],
    path: Path | None = None,
    overrides: Mapping[str, Any] | None = None,
    environ: Mapping[str, str] | None = None,
    env_section: str | None = None,
) -> M:
    """Build ``model`` from defaults, ``path``, the environment and ``overrides``.

    ``env_section`` restricts the environment to one subtree (e.g. ``"rig"``) when ``model`` is
    that section's model rather than the whole configuration.
    """
    data: dict[str, Any] = read_toml(path) if path is not None else {}
    env = env_overrides(os.environ if environ is None else environ)
    if env_section is not None:
        env = env.get(env_section, {})
    data = _deep_merge(data, env)
    if overrides:
        data = _deep_merge(data, overrides)
    try:
        return validate_config(model, data)
    except ValidationError as err:
        source = f"configuration ({path})" if path is not None else "configuration"
        raise ConfigError(describe_validation_error(err, source)) from None


class Settings(BaseModel):
    """The whole configuration file: one section per concern."""

    model_config = ConfigDict(extra="forbid", strict=True)

    rig: RigConfig = Field(default_factory=RigConfig)
    collector: CollectorConfig = Field(default_factory=CollectorConfig)
    training: TrainingConfig = Field(default_factory=TrainingConfig)
