"""The wire between a controller node and its law host: one JSON object per line each way.

    -> {"op": "start", "spec": "pkg.mod:Class", "plant": {...}, "gains": {...}, "path": [...]}
    <- {"ok": true, "name": "my-law"} | {"ok": false, "kind": "config"|"law", "error": "..."}
    -> {"op": "init", "m": [t_s, x_m, v_m_per_s, dt_s], "r": [x_d, v_d, a_d]}
    -> {"op": "step", "m": [...], "r": [...]}
    <- {"ok": true, "u": thrust_N, "d": {diagnostics}, "busy_s": compute time}

The node's side (:mod:`controller.sandbox`) builds the requests and judges the replies; the host's
side (:mod:`controller.law_host`) reads the requests and writes a law's command as plain values.
Compute time is wall time minus the time a process waited for a CPU (:func:`run_delay_s`), so a
loaded machine does not make a law late, a ``sleep`` does.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from controller.api import Command, Diagnostics, Measurement, PlantSpec, Reference
from protocol.errors import ConfigError, LawError
from protocol.tables import short

#: Longest reply line accepted from the host.
REPLY_MAX_BYTES = 1 << 16
SATURATIONS = ("None", "Lower", "Upper")


def run_delay_s(pid: int) -> float:
    """Time ``pid`` has spent runnable but waiting for a CPU (0 where Linux schedstat lacks)."""
    try:
        return int(Path(f"/proc/{pid}/schedstat").read_text().split()[1]) * 1e-9
    except (OSError, IndexError, ValueError):
        return 0.0


def encode_line(request: Mapping[str, Any]) -> bytes:
    """One request or reply as its line on the pipe."""
    return json.dumps(request, default=str).encode() + b"\n"


def start_request(
    spec: str, plant: PlantSpec, gains: Mapping[str, Any], path: list[str]
) -> dict[str, Any]:
    """The ``start`` request; :class:`ConfigError` when the gains are not plain values."""
    try:
        plain = json.loads(json.dumps(dict(gains), default=str))
    except (TypeError, ValueError) as err:
        raise ConfigError(f"--law {spec!r}: gains are not plain values: {err}") from err
    return {
        "op": "start",
        "spec": spec,
        "plant": dataclasses.asdict(plant),
        "gains": plain,
        "path": path,
    }


def call_request(op: str, m: Measurement, r: Reference) -> dict[str, Any]:
    """An ``init`` or ``step`` request."""
    return {
        "op": op,
        "m": [m.t_s, m.position_m, m.velocity_m_per_s, m.dt_s],
        "r": [r.x_d_m, r.v_d_m_per_s, r.a_d_m_per_s2],
    }


def call_inputs(request: Mapping[str, Any]) -> tuple[Measurement, Reference]:
    """The measurement and reference of an ``init`` or ``step`` request (host side)."""
    return Measurement(*request["m"]), Reference(*request["r"])


def number(value: Any, what: str) -> float:
    """A number of a reply; :class:`LawError` names what is not one."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise LawError(f"{what} is {short(value)}, not a number")
    try:
        return float(value)
    except OverflowError:
        raise LawError(f"{what} is an integer beyond any float") from None


def command_of(reply: Mapping[str, Any]) -> Command:
    """The law's command in a ``step`` reply; :class:`LawError` on a value that is not one."""
    thrust = number(reply.get("u"), "the thrust")
    raw = reply.get("d") or {}
    values: dict[str, Any] = {}
    for f in dataclasses.fields(Diagnostics):
        if f.name not in raw:
            continue
        value = raw[f.name]
        if f.name == "saturation":
            if value not in SATURATIONS:
                raise LawError(f"diagnostics.saturation is {value!r}; valid: {SATURATIONS}")
        elif f.name == "adaptation_frozen":
            value = bool(value)
        else:
            value = number(value, f"diagnostics.{f.name}")
        values[f.name] = value
    return Command(thrust, Diagnostics(**values))


def plain_command(command: Any) -> dict[str, Any]:
    """A law's command as the plain values of a ``step`` reply (host side)."""
    if not isinstance(command, Command):
        raise TypeError(
            f"step() returned {type(command).__name__}, expected (state, controller.api.Command)"
        )
    d = command.diagnostics
    diag = dataclasses.asdict(d) if isinstance(d, Diagnostics) else {}
    u = command.thrust_N
    return {
        "u": u if isinstance(u, int | float) and not isinstance(u, bool) else str(u),
        "d": {
            k: (v if isinstance(v, int | float | str | bool) else str(v)) for k, v in diag.items()
        },
    }
