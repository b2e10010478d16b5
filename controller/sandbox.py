"""A user's law (``--law module:Class``) runs in its own process: whatever it does, the node lives.

The controller node, in a thread of the bench on the ``virtual`` bus or in its own process on
every other bus, never imports a user's module. :class:`SandboxedLaw` starts a *law host*
(``python -m controller.sandbox``) and talks to it over two pipes, one JSON object per line:

    -> {"op": "start", "spec": "pkg.mod:Class", "plant": {...}, "gains": {...}}
    <- {"ok": true, "name": "my-law"} | {"ok": false, "kind": "config"|"law", "error": "..."}
    -> {"op": "init", "m": [t_s, x_m, v_m_per_s, dt_s], "r": [x_d, v_d, a_d]}
    -> {"op": "step", "m": [...], "r": [...]}
    <- {"ok": true, "u": thrust_N, "d": {diagnostics}, "busy_s": compute time}

The law's state stays in the host (it may be any value). The host's own stdout is the reply pipe;
what the law prints goes to stderr. What the law can do, and what the node makes of it:

- raises, returns something that is not a Command, a thrust that is not a finite number or beyond
  :data:`THRUST_SANITY_FACTOR` x the upper bound (controller/loop.py), or the host dies
  (``os._exit``, a segfault): :class:`LawError`; the node latches ``Fault``/``InternalError``.
- takes longer than its **compute budget** for one step: :class:`LawOverrunError`; the node
  latches ``Fault``/``ComputeOverrun``. The budget is one control period (``plant.period_s``);
  compute time is the wall time of ``step()`` minus the time the host waited for a CPU (Linux
  ``/proc/<pid>/schedstat``), so a loaded machine does not make a law late, a ``sleep`` does.
  While no answer has come, the node measures the host the same way from outside and stops it
  once the budget is spent; when an answer is there, the host's own figure decides.

A bad ``module:Class`` (no such module, class or method) or bad gains (``ConfigError``,
``TypeError`` in ``from_config``) is a :class:`~protocol.errors.ConfigError`: exit 2.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import select
import subprocess
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from controller.api import Command, Diagnostics, Measurement, PlantSpec, Reference
from protocol.errors import ConfigError, LawError, LawOverrunError
from protocol.tables import short

#: Wall-clock guard for the host to import the law and build it (liveness only).
START_TIMEOUT_S = 30.0
#: Longest reply line accepted from the host.
REPLY_MAX_BYTES = 1 << 16
#: Address space the law host may use: a law that allocates without bound fails alone.
LAW_MEMORY_MAX_BYTES = 4 << 30
_SATURATIONS = ("None", "Lower", "Upper")


def _run_delay_s(pid: int) -> float:
    """Time ``pid`` has spent runnable but waiting for a CPU (0 where Linux schedstat lacks)."""
    try:
        return int(Path(f"/proc/{pid}/schedstat").read_text().split()[1]) * 1e-9
    except (OSError, IndexError, ValueError):
        return 0.0


def _number(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise LawError(f"{what} is {short(value)}, not a number")
    try:
        return float(value)
    except OverflowError:
        raise LawError(f"{what} is an integer beyond any float") from None


class SandboxedLaw:
    """A :class:`~controller.api.ControlLaw` whose ``step`` runs in a law host process.

    :param spec: ``package.module:Class``.
    :param plant: the controller's datasheet view of the plant.
    :param gains: the law's table (JSON-able values).
    :param budget_s: compute budget of one step (default: the period, the time between this
        step and the one before, or ``plant.period_s`` at the first step).
    """

    def __init__(
        self, spec: str, plant: PlantSpec, gains: Mapping[str, Any], budget_s: float | None = None
    ) -> None:
        self.spec = spec
        self.plant = plant
        self.gains = dict(gains)
        self.fixed_budget_s = budget_s
        self.budget_s = float(budget_s if budget_s is not None else plant.period_s)
        self.name = spec
        self._proc: subprocess.Popen[bytes] | None = None
        self._buffer = b""
        self.last_busy_s = 0.0
        self._start()

    # ---- host process ---------------------------------------------------------------------

    def _start(self) -> None:
        self.close()
        self._buffer = b""
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "controller.sandbox"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=None,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        try:
            gains = json.dumps(self.gains, default=str)
        except (TypeError, ValueError) as err:
            raise ConfigError(f"--law {self.spec!r}: gains are not plain values: {err}") from err
        self._send(
            {
                "op": "start",
                "spec": self.spec,
                "plant": dataclasses.asdict(self.plant),
                "gains": json.loads(gains),
                "path": [p for p in sys.path if p],
            }
        )
        reply = self._reply(START_TIMEOUT_S, budget=False)
        if not reply.get("ok"):
            message = str(reply.get("error", "failed"))
            self.close()
            if reply.get("kind") == "config":
                raise ConfigError(message)
            raise LawError(f"law {self.spec!r} failed to start: {message}")
        self.name = str(reply.get("name") or self.spec)

    def close(self) -> None:
        """Stop the host (idempotent)."""
        proc, self._proc = self._proc, None
        if proc is None:
            return
        with contextlib.suppress(OSError):
            if proc.stdin is not None:
                proc.stdin.close()
        if proc.poll() is None:
            proc.kill()
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(timeout=5.0)
        if proc.stdout is not None:
            proc.stdout.close()

    def __del__(self) -> None:
        with contextlib.suppress(Exception):
            self.close()

    def _send(self, request: dict[str, Any]) -> None:
        assert self._proc is not None and self._proc.stdin is not None
        try:
            self._proc.stdin.write(json.dumps(request).encode() + b"\n")
            self._proc.stdin.flush()
        except (BrokenPipeError, OSError):
            raise self._died() from None

    def _died(self) -> LawError:
        proc = self._proc
        code = None
        if proc is not None:
            with contextlib.suppress(subprocess.TimeoutExpired):
                code = proc.wait(timeout=1.0)  # it closed its pipe: it is ending or ended
        self.close()
        return LawError(f"law {self.spec!r}: its process ended (exit code {code})")

    def _reply(self, timeout_s: float, *, budget: bool) -> dict[str, Any]:
        """The next reply line. With ``budget``: stop the host once its compute time, measured
        from outside, exceeds the budget while no reply has come."""
        proc = self._proc
        assert proc is not None and proc.stdout is not None
        fd = proc.stdout.fileno()
        sent, delay0 = time.perf_counter(), _run_delay_s(proc.pid)
        while b"\n" not in self._buffer:
            ready, _, _ = select.select([fd], [], [], min(0.01, self.budget_s / 4))
            if ready:
                chunk = os.read(fd, 65536)
                if not chunk:
                    raise self._died()
                self._buffer += chunk
                if len(self._buffer) > REPLY_MAX_BYTES:
                    self.close()
                    raise LawError(
                        f"law {self.spec!r}: a reply longer than {REPLY_MAX_BYTES} bytes"
                    )
                continue
            busy = time.perf_counter() - sent - (_run_delay_s(proc.pid) - delay0)
            if budget and busy > self.budget_s:
                self.close()
                raise LawOverrunError(
                    f"law {self.spec!r}: step() still running after {busy * 1e3:.0f} ms of "
                    f"compute; the budget is one period, {self.budget_s * 1e3:.0f} ms"
                )
            if not budget and time.perf_counter() - sent > timeout_s:
                self.close()
                raise LawError(
                    f"law {self.spec!r}: no answer from its process within {timeout_s:.0f} s"
                )
        line, self._buffer = self._buffer.split(b"\n", 1)
        try:
            reply = json.loads(line)
        except (ValueError, RecursionError):
            self.close()
            raise LawError(f"law {self.spec!r}: unreadable reply {short(line)}") from None
        if not isinstance(reply, dict):
            self.close()
            raise LawError(f"law {self.spec!r}: unreadable reply {short(line)}")
        return reply

    def _call(self, op: str, measurement: Measurement, reference: Reference) -> dict[str, Any]:
        if self._proc is None:
            self._start()  # after a crash or an overrun: a fresh host for the next run
        m = measurement
        if self.fixed_budget_s is None and m.dt_s > 0 and math.isfinite(m.dt_s):
            self.budget_s = m.dt_s  # the period the bench runs (BenchSync), not the datasheet's
        self._send(
            {
                "op": op,
                "m": [m.t_s, m.position_m, m.velocity_m_per_s, m.dt_s],
                "r": [reference.x_d_m, reference.v_d_m_per_s, reference.a_d_m_per_s2],
            }
        )
        reply = self._reply(START_TIMEOUT_S, budget=True)
        busy = reply.get("busy_s", 0.0)
        self.last_busy_s = busy if isinstance(busy, float) else 0.0
        if not reply.get("ok"):
            raise LawError(f"law {self.spec!r} {op}: {reply.get('error', 'failed')}")
        if self.last_busy_s > self.budget_s:
            raise LawOverrunError(
                f"law {self.spec!r}: step() took {self.last_busy_s * 1e3:.0f} ms of compute; the "
                f"budget is one period, {self.budget_s * 1e3:.0f} ms"
            )
        return reply

    # ---- the ControlLaw interface ---------------------------------------------------------

    def initial_state(self, measurement: Measurement, reference: Reference) -> int:
        self._call("init", measurement, reference)
        return 0

    def step(
        self, state: int, measurement: Measurement, reference: Reference
    ) -> tuple[int, Command]:
        reply = self._call("step", measurement, reference)
        thrust = _number(reply.get("u"), "the thrust")
        raw = reply.get("d") or {}
        values: dict[str, Any] = {}
        for f in dataclasses.fields(Diagnostics):
            if f.name not in raw:
                continue
            value = raw[f.name]
            if f.name == "saturation":
                if value not in _SATURATIONS:
                    raise LawError(f"diagnostics.saturation is {value!r}; valid: {_SATURATIONS}")
            elif f.name == "adaptation_frozen":
                value = bool(value)
            else:
                value = _number(value, f"diagnostics.{f.name}")
            values[f.name] = value
        return state + 1, Command(thrust, Diagnostics(**values))


# ---- the host --------------------------------------------------------------------------------


def _busy_since(t0: float, delay0: float) -> float:
    return time.perf_counter() - t0 - (_run_delay_s(os.getpid()) - delay0)


def _plain(command: Any) -> dict[str, Any]:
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


def _confine() -> None:
    """The host dies with the node that started it, and its memory is bounded (Linux)."""
    with contextlib.suppress(Exception):
        import ctypes
        import resource
        import signal

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        if os.getppid() == 1:  # the node was already gone
            os._exit(1)
        _, hard = resource.getrlimit(resource.RLIMIT_AS)
        limit = (
            LAW_MEMORY_MAX_BYTES
            if hard == resource.RLIM_INFINITY
            else min(hard, LAW_MEMORY_MAX_BYTES)
        )
        resource.setrlimit(resource.RLIMIT_AS, (limit, hard))


def _host() -> int:
    """The law host: requests on stdin, replies on the original stdout (prints go to stderr)."""
    _confine()
    out = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)
    sys.stdout = sys.stderr

    def reply(data: dict[str, Any]) -> None:
        out.write(json.dumps(data, default=str) + "\n")

    law: Any = None
    state: Any = None
    for line in sys.stdin:
        request = json.loads(line)
        op = request.get("op")
        if op == "start":
            sys.path[:0] = [p for p in request.get("path", []) if p not in sys.path]
            try:
                from controller.registry import resolve

                cls = resolve(request["spec"])
            except ConfigError as err:
                reply({"ok": False, "kind": "config", "error": str(err)})
                continue
            except Exception as err:  # the user's module raised while importing
                reply({"ok": False, "kind": "law", "error": f"{type(err).__name__}: {err}"})
                continue
            try:
                plant = PlantSpec(**request["plant"])
                law = cls.from_config(plant, request["gains"])
                reply({"ok": True, "name": str(getattr(law, "name", "") or "")})
            except (ConfigError, TypeError) as err:
                reply(
                    {
                        "ok": False,
                        "kind": "config",
                        "error": f"law {request['spec']!r}: bad gains: {err}",
                    }
                )
            except Exception as err:  # whatever the user's from_config raises
                reply({"ok": False, "kind": "law", "error": f"{type(err).__name__}: {err}"})
            continue
        m, r = Measurement(*request["m"]), Reference(*request["r"])
        t0, delay0 = time.perf_counter(), _run_delay_s(os.getpid())
        try:
            if op == "init":
                state = law.initial_state(m, r)
                reply({"ok": True, "busy_s": _busy_since(t0, delay0)})
                continue
            result = law.step(state, m, r)
            busy = _busy_since(t0, delay0)
            if not isinstance(result, tuple) or len(result) != 2:
                raise TypeError(
                    f"step() returned {type(result).__name__}, expected (state, Command)"
                )
            state = result[0]
            reply({"ok": True, "busy_s": busy, **_plain(result[1])})
        except Exception as err:  # whatever the user's law raises is its fault
            reply(
                {
                    "ok": False,
                    "busy_s": _busy_since(t0, delay0),
                    "error": f"{type(err).__name__}: {str(err)[:200]}",
                }
            )
    return 0


if __name__ == "__main__":
    sys.exit(_host())
