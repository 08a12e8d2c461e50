"""The fakes of ur_rtde (tests/hardware/fakes.py) and the driver's view of it (the Protocols in
hardware/ur5.py) against the installed library: every method they define must exist on the
real class with a compatible signature, read from the pybind11 docstrings (the library has no
other introspectable signatures). Skipped, with the reason, when ur_rtde is not installed
(`pip install -e '.[ur5]'`, which `.ci/run` does)."""

from __future__ import annotations

import importlib
import inspect
import re
from dataclasses import dataclass

import pytest

from hardware import ur5
from tests.hardware import fakes

# (module, class) of the real library for each fake and each Protocol of the driver
REAL_CLASSES: dict[type, tuple[str, str]] = {
    fakes.FakeRTDEControl: ("rtde_control", "RTDEControlInterface"),
    fakes.FakeRTDEReceive: ("rtde_receive", "RTDEReceiveInterface"),
    fakes.FakeDashboard: ("dashboard_client", "DashboardClient"),
    ur5.RTDEControl: ("rtde_control", "RTDEControlInterface"),
    ur5.RTDEReceive: ("rtde_receive", "RTDEReceiveInterface"),
    ur5.Dashboard: ("dashboard_client", "DashboardClient"),
}
_OVERLOAD = re.compile(r"^(?:\d+\.\s+)?(\w+)\((.*)\)\s*->\s*(.+?)\s*$")


@dataclass(frozen=True)
class Parameter:
    name: str
    has_default: bool


@dataclass(frozen=True)
class Overload:
    parameters: tuple[Parameter, ...]  # without self
    returns: str


def real_class(fake: type) -> type:
    module, name = REAL_CLASSES[fake]
    try:
        found: type = getattr(importlib.import_module(module), name)
    except ImportError as err:
        pytest.skip(f"ur_rtde is not installed ({err}): pip install -e '.[ur5]'")
    return found


def _split_top_level(text: str) -> list[str]:
    """``a: list[float], b: int = 1`` -> the two parameters (commas inside brackets kept)."""
    parts, depth, current = [], 0, ""
    for char in text:
        depth += char in "[(<{"
        depth -= char in "])>}"
        if char == "," and depth == 0:
            parts.append(current.strip())
            current = ""
        else:
            current += char
    return [*parts, current.strip()] if current.strip() else parts


def pybind_overloads(method: object, name: str) -> list[Overload]:
    """Every signature pybind11 wrote into the docstring (one, or one per overload)."""
    found = []
    for line in (getattr(method, "__doc__", None) or "").splitlines():
        match = _OVERLOAD.match(line.strip())
        if match is None or match[1] != name:
            continue
        params = _split_top_level(match[2])[1:]  # drop self
        found.append(
            Overload(
                tuple(Parameter(p.split(":")[0].strip(), "=" in p) for p in params),
                match[3].strip(),
            )
        )
    return found


def defined_methods(cls: type) -> list[str]:
    own = {k: v for k, v in vars(cls).items() if inspect.isfunction(v)}
    return sorted(name for name in own if not name.startswith("_"))


def _normalise(annotation: str) -> str:
    return annotation.replace("Sequence[float]", "list[float]").replace(" ", "")


def compatible(method: object, overload: Overload) -> str | None:
    """Why a call the fake or the driver allows could fail on the real method (None: it can't)."""
    signature = inspect.signature(method)  # type: ignore[arg-type]
    ours = [p for p in list(signature.parameters.values())[1:]]
    if len(ours) > len(overload.parameters):
        return f"takes {len(ours)} parameters, the library {len(overload.parameters)}"
    for mine, real in zip(ours, overload.parameters, strict=False):
        if mine.name != real.name:
            return f"parameter {mine.name!r} is {real.name!r} in the library"
        if mine.default is not inspect.Parameter.empty and not real.has_default:
            return f"{mine.name!r} has a default here but not in the library"
    missing = [p.name for p in overload.parameters[len(ours) :] if not p.has_default]
    if missing:
        return f"lacks the library's required {missing}"
    returns = signature.return_annotation
    unchecked = not isinstance(returns, str) or returns == "object"
    if not unchecked and _normalise(returns) != _normalise(overload.returns):
        return f"returns {returns}, the library {overload.returns}"
    return None


CASES = [(cls, name) for cls in REAL_CLASSES for name in defined_methods(cls)]


@pytest.mark.parametrize(
    ("ours", "name"),
    CASES,
    ids=[f"{c.__module__.split('.')[-1]}.{c.__name__}.{n}" for c, n in CASES],
)
def test_every_method_exists_on_ur_rtde_with_a_compatible_signature(ours: type, name: str) -> None:
    real = real_class(ours)
    assert hasattr(real, name), f"{real.__name__} has no {name}"
    overloads = pybind_overloads(getattr(real, name), name)
    assert overloads, f"no signature in the docstring of {real.__name__}.{name}"
    reasons = [compatible(getattr(ours, name), overload) for overload in overloads]
    assert None in reasons, f"{ours.__name__}.{name}: {reasons}"


def test_the_driver_constructs_the_interfaces_as_the_library_takes_them() -> None:
    """URRTDEBackend calls RTDE*Interface(host, frequency) and DashboardClient(host)."""
    for module, name, passed in (
        ("rtde_control", "RTDEControlInterface", 2),
        ("rtde_receive", "RTDEReceiveInterface", 2),
        ("dashboard_client", "DashboardClient", 1),
    ):
        try:
            real = getattr(importlib.import_module(module), name)
        except ImportError as err:
            pytest.skip(f"ur_rtde is not installed ({err})")
        (overload,) = pybind_overloads(real.__init__, "__init__")
        assert len(overload.parameters) >= passed
        assert all(p.has_default for p in overload.parameters[passed:])
