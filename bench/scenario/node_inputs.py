"""What each node of a run is given, written to the run folder and checked before any node starts.

- The **rig emulator** gets ``rig.toml`` in the run folder: the scenario's rig file with the
  factors of its ``[rig.perturb]`` table applied (:mod:`bench.scenario.perturb`); unperturbed, a
  copy.
- The **controller** (the DUT) gets its own datasheet, ``controller/configs/<family>.toml``,
  where the family is the rig file's ``[rig] name`` up to its first ``-`` (``lab``, ``machine``;
  ``lab-hydraulic`` is of the ``lab`` family), or the scenario's ``controller_datasheet``. Never
  the emulator's rig file: the emulated plant may differ from what the DUT believes, as a real
  one does.

Both are checked with the nodes' own ``--check`` (their public ``main``) in this process, so a
bad value is a one-line :class:`ConfigError` (exit 2) before anything starts.
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from bench.scenario.model import Scenario
from bench.scenario.perturb import apply_factors, rig_to_toml
from protocol.errors import ConfigError
from protocol.files import read_toml, shipped_names, shipped_or_path


def _package_dir(package: str, sub: str) -> Path:
    """``<package>/<sub>`` without importing the package's code."""
    spec = importlib.util.find_spec(package)
    assert spec is not None and spec.submodule_search_locations, package
    return Path(next(iter(spec.submodule_search_locations))) / sub


def rigs_dir() -> Path:
    """The rig emulator's shipped rig files."""
    return _package_dir("rig_emulator", "rigs")


def configs_dir() -> Path:
    """The controller's shipped datasheets."""
    return _package_dir("controller", "configs")


def _base(scenario: Scenario) -> Path | None:
    """A path named in a scenario is relative to the scenario file."""
    return Path(scenario.source).parent if scenario.source else None


def rig_source(scenario: Scenario) -> Path:
    """The scenario's rig file (shipped by name, or a path relative to the scenario)."""
    return shipped_or_path(scenario.rig, rigs_dir(), "rig", base=_base(scenario))


def rig_is_shipped(scenario: Scenario) -> bool:
    """True when the scenario's rig is a shipped one (every machine with the bench has it)."""
    return rig_source(scenario).parent == rigs_dir()


def rig_document(scenario: Scenario) -> dict[str, Any]:
    """The scenario's rig file (unperturbed) as a TOML document."""
    return read_toml(rig_source(scenario), "rig")


def write_rig_file(scenario: Scenario, folder: Path) -> Path:
    """``folder/rig.toml``: the emulator's rig file of this run, perturbed as the scenario says."""
    source = rig_source(scenario)
    doc = apply_factors(read_toml(source, "rig"), scenario.rig_perturb)
    factors = ", ".join(f"{k} x {v!r}" for k, v in scenario.rig_perturb.items())
    header = f"The emulated rig of this run: {source.name}" + (
        f", perturbed by the scenario's [rig.perturb]: {factors}" if factors else ""
    )
    check_fits_rig(scenario, doc, scenario.rig)
    path = folder / "rig.toml"
    path.write_text(rig_to_toml(doc, header))
    return path


def check_fits_rig(scenario: Scenario, rig_doc: dict[str, Any], rig_name: str) -> None:
    """The scenario asks what the rig can do: the reference's start inside the stroke, every
    soil load inside the load cylinders' range (a value beyond it would end as the
    DUT's fail: an encoder at the end stop, a load the rig cannot make). Keys the rig file lacks
    are left to the emulator's own check.

    :raises ConfigError: one line naming the scenario key, the value and the rig's range.
    """
    where = scenario.source or scenario.name
    stroke, load = rig_doc.get("stroke"), rig_doc.get("load")
    lo_mm: float | None
    hi_mm: float | None
    try:
        lo_mm = float(stroke["stroke_min_m"]) * 1e3  # type: ignore[index]
        hi_mm = float(stroke["stroke_max_m"]) * 1e3  # type: ignore[index]
    except (KeyError, TypeError, ValueError):
        lo_mm = hi_mm = None
    if lo_mm is not None and hi_mm is not None:
        positions = [  # start.position_mm: the emulator's own --start-position-mm check
            ("trajectory.start_mm", scenario.trajectory_start_mm),
        ] + [
            (f"load[{i}].from_mm", change.from_mm)
            for i, change in enumerate(scenario.loads)
            if change.from_mm is not None
        ]
        for key, value in positions:
            if not lo_mm <= value <= hi_mm:
                raise ConfigError(
                    f"{where}: {key}: {value:g} mm is outside the stroke of rig {rig_name!r}; "
                    f"valid: [{lo_mm:g}, {hi_mm:g}] mm"
                )
    try:
        max_kN = float(load["load_area_m2"]) * float(load["load_pressure_max_Pa"]) * 1e-3  # type: ignore[index]
    except (KeyError, TypeError, ValueError):
        return
    for i, change in enumerate(scenario.loads):
        if not 0.0 <= change.force_kN <= max_kN * (1 + 1e-9):
            raise ConfigError(
                f"{where}: load[{i}].force_kN: {change.force_kN:g} kN is beyond what the load "
                f"cylinders of rig {rig_name!r} can make; valid: [0, {max_kN:.1f}] kN"
            )


def controller_datasheet(scenario: Scenario) -> str:
    """The DUT's datasheet: the scenario's ``controller_datasheet``, else the rig's family."""
    configs = configs_dir()
    if scenario.controller_datasheet:
        path = shipped_or_path(
            scenario.controller_datasheet, configs, "controller datasheet", base=_base(scenario)
        )
        return str(path)
    rig = rig_document(scenario).get("rig", {})
    rig_name = rig.get("name") if isinstance(rig, dict) else None
    family = rig_name.split("-")[0] if isinstance(rig_name, str) else None
    names = ", ".join(shipped_names(configs))
    if family not in shipped_names(configs):
        raise ConfigError(
            f"rig {scenario.rig!r} (named {rig_name!r}) is of family {family!r}, "
            f"which has no controller datasheet ({names}); set "
            "controller_datasheet in the scenario"
        )
    return str(configs / f"{family}.toml")


def check_node(main: Callable[..., int], argv: Sequence[str], who: str) -> None:
    """Run a node's ``main([... , "--check"])`` here; its one-line complaint (exit 2) as
    ConfigError. Any other failure (a user's law that crashes while starting: exit 1) is the
    node's own, and the run will show it."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        code = main([*argv, "--check"])
    if code == 2:
        lines = [line for line in err.getvalue().splitlines() if line.strip()]
        raise ConfigError(lines[-1] if lines else f"the {who} refuses its options (exit {code})")


def rig_file_error(
    scenario: Scenario, err: ConfigError, rig_main: Callable[..., int], argv: Sequence[str]
) -> ConfigError:
    """The rig emulator refused its command line ``argv`` (``err``), whose ``--rig`` is this
    run's re-written copy of the scenario's rig file. The same check with the scenario's own file
    in its place names the user's file and line (or refuses what is not the file, as before); if
    that passes and the scenario perturbs the rig, ``[rig.perturb]`` made the value bad, and the
    complaint says so."""
    source = rig_source(scenario)
    own_argv = list(argv)
    own_argv[own_argv.index("--rig") + 1] = str(source)
    try:
        check_node(rig_main, own_argv, "rig_emulator")
    except ConfigError as own:
        return own
    if not scenario.rig_perturb:
        return err
    factors = ", ".join(f"{k} x {v!r}" for k, v in scenario.rig_perturb.items())
    return ConfigError(
        f"{err} ({source.name} perturbed by the scenario's [rig.perturb]: {factors})"
    )


def check_rig_text(text: str, origin: str) -> None:
    """:class:`ConfigError` unless ``text`` is a rig file the emulator accepts (its ``--check``)."""
    import tempfile

    from rig_emulator.cli import main

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "rig.toml"
        path.write_text(text)
        try:
            check_node(main, ["--rig", str(path), "--bus", "virtual"], "rig emulator")
        except ConfigError as err:
            raise ConfigError(f"{origin}: {str(err).replace(str(path), 'rig.toml')}") from None
