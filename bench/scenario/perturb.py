"""Perturbing the emulated plant: multiply values of a rig file by factors.

A scenario's ``[rig.perturb]`` table (and a campaign's plant variants) name values of the rig
file by dotted key, section and key (``"friction.sigma2_N_s_per_m" = 0.5``), each with a finite
factor > 0. The perturbed rig file is what the emulator runs; the controller never sees it (it
keeps its own datasheet), so the emulated plant differs from what the controller believes.

Pure functions on plain data: the rig file's own loader validates the result.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping
from typing import Any, Literal, overload

from protocol.errors import ConfigError
from protocol.files import toml_document
from protocol.tables import short

#: Largest factor accepted; beyond it a value is not a perturbation but another plant.
FACTOR_MAX = 1e6
#: Smallest factor accepted (> 0: a factor never flips a sign or zeroes a value).
FACTOR_MIN = 1e-6


def _flatten(
    table: Mapping[str, object], prefix: str, where: str, out: dict[str, object], depth: int = 0
) -> None:
    """``{"friction": {"sigma2": 0.5}}`` and ``{"friction.sigma2": 0.5}`` both give
    ``{"friction.sigma2": 0.5}``."""
    if depth > 2:
        raise ConfigError(
            f"{where}: {prefix.rstrip('.')}: nested too deep; a key is "
            "'section.key' of the rig file"
        )
    for key, value in table.items():
        if not isinstance(key, str):
            raise ConfigError(f"{where}: {key!r}: a key must be 'section.key' of the rig file")
        full = f"{prefix}{key}"
        if isinstance(value, Mapping):
            _flatten(value, f"{full}.", where, out, depth + 1)
        else:
            out[full] = value


def _factor(key: str, value: object, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(
            f"{where}: {key}: {short(value)} is not a number; valid: a factor in "
            f"[{FACTOR_MIN:g}, {FACTOR_MAX:g}]"
        )
    x = float(value) if abs(value) < 1e308 else math.inf  # a TOML integer beyond any float
    if not math.isfinite(x) or not FACTOR_MIN <= x <= FACTOR_MAX:
        raise ConfigError(
            f"{where}: {key}: factor {short(value)} is out of range; valid: a finite "
            f"factor in [{FACTOR_MIN:g}, {FACTOR_MAX:g}]"
        )
    return x


@overload
def parse_factors(
    table: Mapping[str, object], where: str, allow_ranges: Literal[False] = False
) -> dict[str, float]: ...


@overload
def parse_factors(
    table: Mapping[str, object], where: str, allow_ranges: Literal[True]
) -> dict[str, float | tuple[float, float]]: ...


def parse_factors(table: Mapping[str, object], where: str, allow_ranges: bool = False) -> Any:
    """Validate a table of factors: dotted keys of the rig file → finite factor > 0.

    Nested tables are flattened (``friction = {sigma2_N_s_per_m = 0.5}`` is
    ``"friction.sigma2_N_s_per_m" = 0.5``). With ``allow_ranges`` a value may also be a
    ``[lo, hi]`` pair (lo <= hi, both factors), returned as a tuple, for the caller to draw from.
    Whether a key exists in the rig file is checked by :func:`apply_factors`.

    :raises ConfigError: ``where: key: ...`` naming the bad value and the valid range.
    """
    if not isinstance(table, Mapping):
        raise ConfigError(f"{where}: {short(table)} must be a table of 'section.key' = factor")
    flat: dict[str, object] = {}
    _flatten(table, "", where, flat)
    factors: dict[str, float | tuple[float, float]] = {}
    for key, value in flat.items():
        if key.count(".") != 1 or not all(key.split(".")):
            raise ConfigError(
                f"{where}: {key}: not a key of the rig file; a key is "
                "'section.key' (e.g. \"friction.sigma2_N_s_per_m\")"
            )
        if isinstance(value, list):
            if not allow_ranges:
                raise ConfigError(
                    f"{where}: {key}: {short(value)}: a range is not allowed here; give one factor"
                )
            if len(value) != 2:
                raise ConfigError(
                    f"{where}: {key}: {short(value)} must be one factor or a pair [lo, hi]"
                )
            lo, hi = (_factor(key, v, where) for v in value)
            if lo > hi:
                raise ConfigError(f"{where}: {key}: [{lo!r}, {hi!r}]: lo must not exceed hi")
            factors[key] = (lo, hi)
        else:
            factors[key] = _factor(key, value, where)
    return factors


def perturbable_keys(rig_doc: Mapping[str, Any]) -> list[str]:
    """The dotted keys of ``rig_doc`` a factor may multiply (its numeric values)."""
    keys = []
    for section, content in rig_doc.items():
        if isinstance(content, Mapping):
            for key, value in content.items():
                if isinstance(value, int | float) and not isinstance(value, bool):
                    keys.append(f"{section}.{key}")
    return sorted(keys)


def apply_factors(rig_doc: dict[str, Any], factors: Mapping[str, float]) -> dict[str, Any]:
    """A new rig document with each named value multiplied by its factor.

    :raises ConfigError: a key that is not a numeric value of the rig file (names it and the
        valid keys), or a factor that is not a finite number > 0.
    """
    valid = perturbable_keys(rig_doc)
    out = copy.deepcopy(rig_doc)
    for key, factor in factors.items():
        if key not in valid:
            raise ConfigError(
                f"rig.perturb: {short(key)} is not a number of the rig file; valid "
                f"keys: {', '.join(valid)}"
            )
        x = _factor(key, factor, "rig.perturb")
        section, name = key.split(".")
        value = float(out[section][name]) * x
        if not math.isfinite(value):
            raise ConfigError(f"rig.perturb: {key}: {out[section][name]!r} x {x!r} is not finite")
        out[section][name] = value
    return out


def rig_to_toml(rig_doc: Mapping[str, Any], header: str = "") -> str:
    """``rig_doc`` (sections of plain values) as TOML text, e.g. the run folder's ``rig.toml``;
    ``header`` goes on top as comment lines."""
    return toml_document(rig_doc, header)
