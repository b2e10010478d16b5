"""A user's law (``--law module:Class``) runs in its own process: whatever it does, the node lives.

The controller node, in a thread of the bench on the ``virtual`` bus or in its own process on
every other bus, never imports a user's module. :class:`SandboxedLaw` starts a *law host*
(``python -m controller.law_host``, :mod:`controller.law_host`) and talks to it over two pipes,
one JSON object per line (:mod:`controller.law_wire`). The law's state stays in the host (it may
be any value). What the law can do, and what the node makes of it:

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
import json
import math
import os
import select
import signal
import subprocess
import sys
import time
from collections.abc import Mapping
from typing import Any

from controller.api import Command, Measurement, PlantSpec, Reference
from controller.law_wire import (
    REPLY_MAX_BYTES,
    call_request,
    command_of,
    encode_line,
    run_delay_s,
    start_request,
)
from protocol.errors import ConfigError, LawError, LawOverrunError
from protocol.tables import short

__all__ = [
    "REPLY_MAX_BYTES",
    "START_TIMEOUT_S",
    "LawError",
    "LawOverrunError",
    "SandboxedLaw",
]

#: Wall-clock guard for the host to import the law and build it (liveness only).
START_TIMEOUT_S = 30.0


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
        request = start_request(self.spec, self.plant, self.gains, [p for p in sys.path if p])
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "controller.law_host"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=None,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        self._send(request)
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
            self._proc.stdin.write(encode_line(request))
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
        how = f"exit code {code}"
        if code is not None and code < 0:  # killed by a signal: a crash in native code, say
            with contextlib.suppress(ValueError):
                how += f", {signal.Signals(-code).name}"
        return LawError(f"law {self.spec!r}: its process ended ({how})")

    def _reply(self, timeout_s: float, *, budget: bool) -> dict[str, Any]:
        """The next reply line. With ``budget``: stop the host once its compute time, measured
        from outside, exceeds the budget while no reply has come."""
        proc = self._proc
        assert proc is not None and proc.stdout is not None
        fd = proc.stdout.fileno()
        sent, delay0 = time.perf_counter(), run_delay_s(proc.pid)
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
            busy = time.perf_counter() - sent - (run_delay_s(proc.pid) - delay0)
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
        self._send(call_request(op, m, reference))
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
        return state + 1, command_of(reply)
