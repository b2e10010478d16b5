"""Campaign files: the public TOML format of a run matrix, validated into frozen dataclasses.

A campaign is scenarios x controllers x seeds x plant perturbations (fixed factors, or
Monte-Carlo draws of uniform factor ranges from a seeded generator), with an optional
``[faults]`` table applied to every run. The format is documented in ``docs/campaigns.md``.
Every error names the key and, where it is in the file, its line.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from bench.scenario.perturb import parse_factors
from protocol import realtime
from protocol.errors import ConfigError
from protocol.files import parse_toml, read_text, where
from protocol.tables import short

BUSES = ("virtual", "zenoh")
MODES = ("lockstep", "realtime")
#: which runs get a rerun recording: every one while it runs, or rebuilt afterwards from the
#: CAN log for the failed and worst ones only, or none
RRD_MODES = ("all", "failed", "none")
DEFAULT_CELL_TIMEOUT_S = 1800.0
#: Longest wall-clock limit of one cell (as ``--cell-timeout-s``).
CELL_TIMEOUT_MAX_S = 1e7
_WORD = re.compile(r"[A-Za-z0-9_.-]+")
_CONTROLLER = re.compile(r"[A-Za-z0-9_.-]+(:[A-Za-z_][A-Za-z0-9_]*)?|fmu:\S.*\.fmu")
_TOP_KEYS = (
    "name",
    "description",
    "scenarios",
    "controllers",
    "seeds",
    "bus",
    "mode",
    "draw_seed",
    "rrd",
    "cell_timeout_s",
    "perturb",
    "faults",
    "max_cells",
    "rt",
)
_PERTURB_KEYS = ("name", "draws")
MAX_DRAWS = 100000
#: Most runs a campaign may expand to unless its file sets ``max_cells`` (docs/campaigns.md).
MAX_CELLS = 10000


@dataclass(frozen=True)
class Perturbation:
    """One plant variant of the matrix: fixed factors, plus ``[lo, hi]`` ranges when drawn.

    ``draws`` is ``None`` for a fixed variant (one column of the matrix) and the number of
    Monte-Carlo plants otherwise (``draws`` columns, each with its own factors).
    """

    name: str
    factors: dict[str, float] = field(default_factory=dict)
    ranges: dict[str, tuple[float, float]] = field(default_factory=dict)
    draws: int | None = None


@dataclass(frozen=True)
class Campaign:
    """One validated campaign file."""

    name: str
    description: str
    scenarios: tuple[str, ...]
    controllers: tuple[str, ...]
    seeds: tuple[int, ...]
    bus: str = "virtual"
    mode: str = "lockstep"
    perturbations: tuple[Perturbation, ...] = (Perturbation("nominal"),)
    faults: dict[str, Any] = field(default_factory=dict)
    draw_seed: int = 0
    rrd: str = "all"
    cell_timeout_s: float = DEFAULT_CELL_TIMEOUT_S
    #: ``rt = true``: every cell under the realtime profile, as ``bench run --rt``
    rt: bool = False
    source: str = "<campaign>"

    text: str = field(default="", repr=False, compare=False)

    @property
    def base_dir(self) -> Path:
        """Scenario paths are relative to the campaign file's folder."""
        source = Path(self.source)
        return source.parent if source.is_file() else Path.cwd()

    def cell_scenario(self, scenario: Any) -> Any:
        """A cell's scenario: with ``rt = true``, under the realtime profile (its
        ``[realtime] rt``, which the cell's run reads as ``--rt``)."""
        return replace(scenario, rt=True) if self.rt else scenario

    def error(
        self, key: str, message: str, index: int | None = None, label: str | None = None
    ) -> ConfigError:
        """``file:line: key: message`` (``key`` inside the ``index``-th ``[[perturb]]``)."""
        return _Checker(self.text, self.source).error(key, message, index, label)


def _where(text: str, origin: str, key: str, index: int | None = None) -> str:
    """``origin:line`` where ``key`` is assigned: at the top level, or in the ``index``-th
    ``[[perturb]]`` table."""
    return where(text, origin, key, "" if index is None else "perturb", index)


class _Checker:
    """Raises :class:`ConfigError` as ``file:line: key: message``."""

    def __init__(self, text: str, origin: str) -> None:
        self.text, self.origin = text, origin

    def error(
        self, key: str, message: str, index: int | None = None, label: str | None = None
    ) -> ConfigError:
        return ConfigError(
            f"{_where(self.text, self.origin, key, index)}: {label or key}: {message}"
        )

    def names(
        self, data: dict[str, Any], key: str, pattern: re.Pattern[str], what: str
    ) -> tuple[str, ...]:
        value = data.get(key)
        if not isinstance(value, list) or not value:
            raise self.error(key, f"{short(value)} must be a non-empty list of {what}")
        for i, item in enumerate(value):
            if not isinstance(item, str) or not pattern.fullmatch(item):
                raise self.error(key, f"{short(item)} is not {what}", label=f"{key}[{i}]")
            if item in value[:i]:
                raise self.error(key, f"{short(item)} is listed twice", label=f"{key}[{i}]")
        return tuple(value)


def parse_campaign(text: str, origin: str = "<campaign>") -> Campaign:
    """Validate campaign TOML ``text``; ``origin`` names it in error messages.

    Scenario names and rig keys are checked later, by :func:`bench.campaign.cells.expand`,
    which loads the scenarios.

    :raises ConfigError: a syntax error, an unknown or missing key, or a value out of range.
    """
    chk = _Checker(text, origin)
    data = parse_toml(text, origin)
    for key in data:
        if key not in _TOP_KEYS:
            raise chk.error(key, f"unknown key; valid keys: {list(_TOP_KEYS)}")
    name = data.get("name")
    if not isinstance(name, str) or not _WORD.fullmatch(name):
        raise chk.error("name", f"{short(name)} must be a word of letters, digits, _ . -")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise chk.error("description", f"{short(description)} must be a string")
    scenarios = chk.names(
        data, "scenarios", re.compile(r"\S(.*\S)?"), "a built-in scenario name or a TOML path"
    )
    controllers = chk.names(data, "controllers", _CONTROLLER, "a controller name or module:Class")
    # imported here: a worker unpickling a cell needs none of the bus, DBC and laws they bring
    from bench.run.options import CONTROLLERS
    from bench.scenario.fault_tables import check_faults

    for i, controller in enumerate(controllers):  # a module:Class is imported by its cells
        if ":" not in controller and controller not in CONTROLLERS:
            raise chk.error(
                "controllers",
                f"{short(controller)} is not one of {list(CONTROLLERS)} or module:Class",
                label=f"controllers[{i}]",
            )
    seeds_raw = data.get("seeds", [0])
    if not isinstance(seeds_raw, list) or not seeds_raw:
        raise chk.error("seeds", f"{short(seeds_raw)} must be a non-empty list of integers")
    for i, seed in enumerate(seeds_raw):
        if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**31:
            raise chk.error(
                "seeds", f"{short(seed)} must be an integer in [0, 2**31)", label=f"seeds[{i}]"
            )
        if seed in seeds_raw[:i]:
            raise chk.error("seeds", f"{short(seed)} is listed twice", label=f"seeds[{i}]")
    bus = data.get("bus", "virtual")
    if bus not in BUSES:
        raise chk.error("bus", f"{short(bus)} is not one of {list(BUSES)}")
    mode = data.get("mode", "lockstep")
    if mode not in MODES:
        raise chk.error("mode", f"{short(mode)} is not one of {list(MODES)}")
    rt = _realtime_key(chk, data.get("rt", False), mode)
    draw_seed = data.get("draw_seed", 0)
    if isinstance(draw_seed, bool) or not isinstance(draw_seed, int) or draw_seed < 0:
        raise chk.error("draw_seed", f"{short(draw_seed)} must be an integer >= 0")
    rrd = data.get("rrd", "all")
    if isinstance(rrd, bool):  # the older form: true = every run, false = none
        rrd = "all" if rrd else "none"
    if rrd not in RRD_MODES:
        raise chk.error("rrd", f"{short(rrd)} is not one of {list(RRD_MODES)}")
    timeout = data.get("cell_timeout_s", DEFAULT_CELL_TIMEOUT_S)
    if (
        isinstance(timeout, bool)
        or not isinstance(timeout, int | float)
        or not 0 < timeout < CELL_TIMEOUT_MAX_S  # nan, inf and an integer beyond any float too
    ):
        raise chk.error(
            "cell_timeout_s",
            f"{short(timeout)} must be a number of seconds > 0 and < {CELL_TIMEOUT_MAX_S:g}",
        )
    faults = data.get("faults", {})
    if not isinstance(faults, dict):
        raise chk.error("faults", "must be a table [faults]")
    check_faults(faults, origin)
    perturbations = _perturbations(chk, data.get("perturb"))
    _check_size(chk, data, (scenarios, controllers, seeds_raw), perturbations)
    return Campaign(
        name=name,
        description=description,
        scenarios=scenarios,
        controllers=controllers,
        seeds=tuple(seeds_raw),
        bus=bus,
        mode=mode,
        perturbations=perturbations,
        faults=faults,
        draw_seed=draw_seed,
        rrd=rrd,
        cell_timeout_s=float(timeout),
        rt=rt,
        source=origin,
        text=text,
    )


def _realtime_key(chk: _Checker, rt: Any, mode: str) -> bool:
    """``rt``: a bool, only with ``mode = "realtime"``, and refused in one line (as ``--rt``)
    where this process may not take the real-time policy."""
    if not isinstance(rt, bool):
        raise chk.error("rt", f"{short(rt)} must be true or false")
    if not rt:
        return False
    if mode != "realtime":
        raise chk.error("rt", f'the realtime profile is for mode = "realtime", not {short(mode)}')
    why = realtime.missing_privilege(realtime.BENCH_PRIORITY)
    if why is not None:
        raise chk.error("rt", why)
    return True


def _check_size(
    chk: _Checker, data: dict[str, Any], axes: tuple[Any, ...], perturbations: Any
) -> None:
    """Refuse, before anything is expanded, a matrix of more than ``max_cells`` runs."""
    limit = data.get("max_cells", MAX_CELLS)
    if isinstance(limit, bool) or not isinstance(limit, int) or not 1 <= limit <= 10**9:
        raise chk.error("max_cells", f"{short(limit)} must be an integer in [1, 1000000000]")
    plants = sum(p.draws or 1 for p in perturbations)
    cells = len(axes[0]) * len(axes[1]) * len(axes[2]) * plants
    if cells > limit:
        raise chk.error(
            "max_cells" if "max_cells" in data else "perturb",
            f"the campaign expands to {cells} runs ({len(axes[0])} scenarios x {len(axes[1])} "
            f"controllers x {len(axes[2])} seeds x {plants} plants): more than max_cells = "
            f"{limit}; set max_cells in the file to run it",
        )


def _perturbations(chk: _Checker, raw: Any) -> tuple[Perturbation, ...]:
    if raw is None:
        return (Perturbation("nominal"),)
    if not isinstance(raw, list) or not all(isinstance(t, dict) for t in raw):
        raise chk.error("perturb", "must be an array of tables [[perturb]]")
    out: list[Perturbation] = []
    for i, table in enumerate(raw):
        label = f"perturb[{i}]"
        name = table.get("name")
        if not isinstance(name, str) or not _WORD.fullmatch(name):
            raise chk.error(
                "name",
                f"{short(name)} must be a word of letters, digits, _ . -",
                i,
                f"{label}.name",
            )
        if any(p.name == name for p in out):
            raise chk.error(
                "name", f"{short(name)} is used by an earlier [[perturb]]", i, f"{label}.name"
            )
        draws = table.get("draws")
        if draws is not None and (
            isinstance(draws, bool) or not isinstance(draws, int) or not 1 <= draws <= MAX_DRAWS
        ):
            raise chk.error(
                "draws",
                f"{short(draws)} must be an integer in [1, {MAX_DRAWS}]",
                i,
                f"{label}.draws",
            )
        factors, ranges = _factors(chk, table, i, allow_ranges=draws is not None)
        out.append(Perturbation(name, factors, ranges, draws))
    return tuple(out)


def _factors(
    chk: _Checker, table: dict[str, Any], index: int, *, allow_ranges: bool
) -> tuple[dict[str, float], dict[str, tuple[float, float]]]:
    """The fixed factors and ``[lo, hi]`` ranges of the ``index``-th ``[[perturb]]``, each
    checked by :func:`bench.scenario.perturb.parse_factors`; errors carry the key's line."""
    label = f"perturb[{index}]"
    factors: dict[str, float] = {}
    ranges: dict[str, tuple[float, float]] = {}
    for key, value in table.items():
        if key in _PERTURB_KEYS:
            continue
        if isinstance(value, list) and not allow_ranges:
            raise chk.error(
                key,
                f"{short(value)}: a [lo, hi] range needs draws = N in this [[perturb]]",
                index,
                f"{label}.{key}",
            )
        try:
            parsed = parse_factors({key: value}, label, allow_ranges=True)
        except ConfigError as err:
            raise ConfigError(f"{_where(chk.text, chk.origin, key, index)}: {err}") from None
        for name, factor in parsed.items():
            if isinstance(factor, tuple):
                ranges[name] = factor
            else:
                factors[name] = factor
    return factors, ranges


def load_campaign(path: str | Path) -> Campaign:
    """Read and validate the campaign file at ``path``.

    :raises ConfigError: unreadable file or bad content (key and line named).
    """
    path = Path(path)
    return parse_campaign(read_text(path, "campaign"), str(path))
