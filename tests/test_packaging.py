"""Packaging: compatible ranges, a constraints file that satisfies them, LICENSE and py.typed."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

REPO = Path(__file__).resolve().parents[1]
PROJECT = tomllib.loads((REPO / "pyproject.toml").read_text())
PACKAGES = ("protocol", "rig_emulator", "controller", "bench")


def _requirements() -> list[Requirement]:
    project = PROJECT["project"]
    own = canonicalize_name(project["name"])
    lines = list(project["dependencies"])
    for extra in project["optional-dependencies"].values():
        lines += extra
    return [r for r in map(Requirement, lines) if canonicalize_name(r.name) != own]


def _pins() -> dict[str, str]:
    pins: dict[str, str] = {}
    for raw in (REPO / ".ci" / "constraints.txt").read_text().splitlines():
        line = raw.split("#")[0].strip()
        if line:
            name, _, version = line.partition("==")
            assert version, f"constraints.txt: {line!r} is not a pin (name==version)"
            pins[canonicalize_name(name)] = version
    return pins


@pytest.mark.parametrize("req", _requirements(), ids=str)
def test_every_requirement_is_a_compatible_range_the_pin_satisfies(req: Requirement) -> None:
    operators = {spec.operator for spec in req.specifier}
    assert operators == {">=", "<"}, f"{req}: want a compatible range >=x.y,<next-major"
    pins = _pins()
    name = canonicalize_name(req.name)
    assert name in pins, f"{req.name} is not pinned in .ci/constraints.txt"
    assert req.specifier.contains(pins[name]), f"the pin {pins[name]} is outside {req}"


def test_runtime_needs_no_test_or_benchmark_tools() -> None:
    runtime = {canonicalize_name(Requirement(r).name) for r in PROJECT["project"]["dependencies"]}
    assert not runtime & {"psutil", "scipy", "pytest", "hypothesis", "ruff", "mypy"}


def test_license_file_is_the_declared_license() -> None:
    assert PROJECT["project"]["license"] == {"text": "Apache-2.0"}
    text = (REPO / "LICENSE").read_text()
    assert "Apache License" in text and "Version 2.0, January 2004" in text


@pytest.mark.parametrize("package", PACKAGES)
def test_each_package_says_it_is_typed(package: str) -> None:
    assert (REPO / package / "py.typed").is_file()
    assert "py.typed" in PROJECT["tool"]["setuptools"]["package-data"][package]


@pytest.mark.parametrize("package", PACKAGES)
def test_every_package_data_pattern_ships_a_file(package: str) -> None:
    """A pattern that matches nothing (a data folder moved, its pattern not) ships nothing."""
    for pattern in PROJECT["tool"]["setuptools"]["package-data"][package]:
        assert list((REPO / package).glob(pattern)), f"{package}: {pattern} matches no file"


def test_every_folder_of_python_code_is_a_package() -> None:
    """``packages.find`` ships a folder only if it has an ``__init__.py``."""
    include = PROJECT["tool"]["setuptools"]["packages"]["find"]["include"]
    assert include == [f"{p}*" for p in ("bench", "rig_emulator", "controller", "protocol")]
    for package in PACKAGES:
        for path in (REPO / package).rglob("*.py"):
            assert (path.parent / "__init__.py").is_file(), f"{path.parent} is no package"
