"""Law names to law objects: the built-in configurations and a user's ``module:Class``.

Built-in names are configurations, not just classes: ``lugre`` and ``lugre-tuned`` are the same
class with different tables of the controller config. A user's law is any importable class with
``from_config(plant, gains)``, ``initial_state`` and ``step`` (:mod:`controller.api`); its gains
come from the config's ``[laws.<module:Class>]`` table, or from ``--gains FILE`` (a TOML table).
A co-simulation FMU is ``fmu:PATH.fmu`` (:mod:`controller.fmu_law`); its table is the config's
``[fmu]`` (:mod:`controller.fmu_model`), or ``--gains FILE``.
Every table may carry ``velocity`` (an estimator name or table, :mod:`controller.estimators`),
which the loop uses and the law never sees.
"""

from __future__ import annotations

import dataclasses
import importlib
import math
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from controller.api import ControlLaw, LawFactory
from controller.baseline import BaselineLaw
from controller.config import RigConfig
from controller.estimators import VelocityEstimator, make_estimator
from controller.fmu_model import FMU_PREFIX
from controller.loop import ControlLoop
from controller.lugre import LuGreLaw
from controller.pid import PidLaw
from protocol.errors import ConfigError
from protocol.files import read_toml

BUILTIN: dict[str, type[Any]] = {
    "lugre": LuGreLaw,
    "lugre-tuned": LuGreLaw,
    "lugre-limited": LuGreLaw,
    "baseline": BaselineLaw,
    "baseline-limited": BaselineLaw,
    "pid": PidLaw,
}
_REQUIRED = ("from_config", "initial_state", "step")
#: Largest magnitude of any finite number in a law's table or its resolved parameters: twelve
#: orders beyond the largest gain the shipped datasheets resolve to (1.5e18, the machine's
#: limited J-adaptation); beyond it the law's products overflow a float within a few steps.
GAIN_ABS_MAX = 1e30
_DOTTED = re.compile(r"[A-Za-z_]\w*(\.[A-Za-z_]\w*)*")


def resolve(spec: str) -> type[Any] | LawFactory:
    """The law class for a built-in name or ``package.module:Class``; for ``fmu:PATH`` the
    factory of :class:`controller.fmu_law.FmuLaw` (fmpy is imported only then).

    :raises ConfigError: unknown name, module that does not import, missing class or method.
    """
    if spec in BUILTIN:
        return BUILTIN[spec]
    if spec.startswith(FMU_PREFIX):
        from controller.fmu_law import FmuLawFactory

        return FmuLawFactory(spec)
    module_name, class_name = _check_spec(spec)
    try:
        module = importlib.import_module(module_name)
    except ImportError as err:
        raise ConfigError(f"--law {spec!r}: cannot import {module_name!r}: {err}") from err
    except SyntaxError as err:
        raise ConfigError(f"--law {spec!r}: {module_name!r} is not valid Python: {err}") from err
    cls: type[Any] | None = getattr(module, class_name, None)
    if cls is None:
        raise ConfigError(f"--law {spec!r}: module {module_name!r} has no {class_name!r}")
    missing = [m for m in _REQUIRED if not callable(getattr(cls, m, None))]
    if missing:
        raise ConfigError(
            f"--law {spec!r}: {class_name} lacks {', '.join(missing)} (the interface is in "
            "controller/api.py: from_config(plant, gains), initial_state(m, r), step(s, m, r))"
        )
    return cls


def _check_spec(spec: str) -> tuple[str, str]:
    """``(module, class)`` of ``package.module:Class``; :class:`ConfigError` if it is not one."""
    module_name, sep, class_name = spec.partition(":")
    if not sep or not _DOTTED.fullmatch(module_name) or not class_name.isidentifier():
        raise ConfigError(
            f"--law {spec[:80]!r}: expected one of {', '.join(BUILTIN)}, module:Class "
            "or fmu:PATH.fmu"
        )
    return module_name, class_name


def read_gains(path: str | Path) -> dict[str, Any]:
    """A TOML file of gains (top-level keys) for ``--gains``."""
    return read_toml(path, "--gains")


def build_loop(
    spec: str,
    config: RigConfig,
    *,
    gains: Mapping[str, Any] | None = None,
    velocity: str | Mapping[str, Any] | None = None,
) -> ControlLoop:
    """The control loop of law ``spec`` on ``config``'s rig.

    :param gains: replaces the config's ``[laws.<spec>]`` table.
    :param velocity: overrides the table's velocity estimator.
    :raises ConfigError: unknown law, bad gains (the key and valid values named).
    """
    fmu = spec.startswith(FMU_PREFIX)
    if gains is not None:
        table = dict(gains)
    else:
        table = dict(config.fmu) if fmu else config.law_table(spec)
    if spec in BUILTIN and not table and gains is None:
        raise ConfigError(f"{config.source}: has no [laws.{spec}] table")
    for key, value in _numbers(table):  # a TOML integer beyond any float names itself
        if isinstance(value, int) and abs(value) > 2**64:
            raise ConfigError(
                f"law {spec!r} on {config.source}: {key}: an integer of "
                f"{len(str(abs(value)))} digits is out of range"
            )
        if math.isfinite(value) and abs(value) > GAIN_ABS_MAX:
            raise ConfigError(
                f"law {spec!r} on {config.source}: {key}: {value!r} is out of range; valid: "
                f"a number of magnitude at most {GAIN_ABS_MAX:g}"
            )
    table_velocity = table.pop("velocity", None)
    try:
        chosen = velocity if velocity is not None else table_velocity
        estimator: VelocityEstimator = make_estimator(  # type: ignore[assignment]
            chosen, resolution_m=config.encoder_resolution_m
        )
    except (TypeError, ValueError, OverflowError) as err:
        raise ConfigError(f"law {spec!r} on {config.source}: velocity: {err}") from None
    plant = config.plant_spec()
    if spec not in BUILTIN:  # a user's code: in its own process (controller/sandbox.py)
        if fmu:  # its model description read here (no native code): a misfit is exit 2 now
            from controller.fmu_model import check_spec

            check_spec(spec, table)
        else:
            _check_spec(spec)
        from controller.sandbox import SandboxedLaw

        user = SandboxedLaw(spec, plant, table)
        return ControlLoop(user, estimator, plant, config.thrust_area_m2, config.trajectory)
    cls = resolve(spec)
    try:
        law: ControlLaw[Any] = cls.from_config(plant, table)
    except ConfigError as err:
        raise ConfigError(f"law {spec!r} on {config.source}: {err}") from err
    except (TypeError, ValueError, OverflowError) as err:
        raise ConfigError(f"law {spec!r} on {config.source}: bad gains: {err}") from err
    for key, value in _numbers(_plain(getattr(law, "params", None)) or {}):
        if math.isfinite(value) and abs(value) > GAIN_ABS_MAX:
            raise ConfigError(
                f"law {spec!r} on {config.source}: {key} resolves to {value!r} (from the "
                f"table's values); valid: a magnitude of at most {GAIN_ABS_MAX:g}"
            )
    if not getattr(law, "name", None) or spec in BUILTIN:
        try:
            law.name = spec
        except AttributeError:
            pass
    return ControlLoop(law, estimator, plant, config.thrust_area_m2, config.trajectory)


def _numbers(table: Mapping[str, Any], prefix: str = "") -> list[tuple[str, float]]:
    """Every number of ``table`` (and of its sub-tables, e.g. ``velocity``), keyed by its path."""
    out: list[tuple[str, float]] = []
    for key, value in table.items():
        if isinstance(value, Mapping):
            out += _numbers(value, f"{prefix}{key}.")
        elif isinstance(value, int | float) and not isinstance(value, bool):
            out.append((f"{prefix}{key}", value))
    return out


def check_datasheet(config: RigConfig) -> None:
    """Every law table of the datasheet, checked as a run would: each built-in law built on it,
    and every number of a user's law's table finite and in range (its code is not started).

    :raises ConfigError: the first table that is not, naming the law and the key.
    """
    for name in config.laws:
        if name in BUILTIN:
            build_loop(name, config)
            continue
        for key, value in _numbers(config.law_table(name)):
            if (isinstance(value, int) and abs(value) > 2**64) or not (
                math.isfinite(value) and abs(value) <= GAIN_ABS_MAX
            ):
                raise ConfigError(
                    f"law {name!r} on {config.source}: {key}: {short_number(value)} is out of "
                    f"range; valid: a finite number of magnitude at most {GAIN_ABS_MAX:g}"
                )


def short_number(value: float) -> str:
    text = repr(value)
    return text if len(text) <= 30 else f"an integer of {len(str(abs(int(value))))} digits"


def _plain(value: Any) -> Any:
    """``value`` as JSON-ready data: dataclasses as tables, tuples as lists, floats as floats."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)  # "inf", "-inf", "nan": JSON has no such numbers
    if isinstance(value, (bool, int, float, str)) or value is None:
        return value
    return repr(value)


def describe(spec: str, config: RigConfig) -> dict[str, Any]:
    """The configuration law ``spec`` runs with on ``config``: what a run's trace records.

    For a built-in law, the parameters after its table was resolved (the reading of the paper,
    the datasheet values, the boxes), the velocity estimator, the plant view and the trajectory.
    A user's law is not started for this: its table is recorded as given.
    :raises ConfigError: as :func:`build_loop`.
    """
    base = {"law": spec, "datasheet": str(config.source)}
    if spec.startswith(FMU_PREFIX):
        from controller.fmu_model import check_spec

        table = dict(config.fmu)
        return {
            **base,
            "class": "fmu",
            "table": _plain(table),
            "fmu": check_spec(spec, table).summary(),
        }
    if spec not in BUILTIN:
        return {**base, "class": spec, "table": _plain(config.law_table(spec))}
    loop = build_loop(spec, config)
    law = loop.law
    return {
        **base,
        "class": f"{type(law).__module__}.{type(law).__qualname__}",
        "params": _plain(getattr(law, "params", None)),
        "velocity": {"estimator": type(loop.estimator).__name__, **_plain(loop.estimator)},
        "plant": _plain(loop.plant),
        "thrust_area_m2": loop.thrust_area_m2,
        "trajectory": _plain(loop.trajectory),
    }
