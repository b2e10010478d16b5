"""The law host: ``python -m controller.law_host``, the process a user's law runs in.

It reads requests on stdin and answers on the original stdout (:mod:`controller.law_wire`); what
the law prints goes to stderr. It dies with the node that started it (``PR_SET_PDEATHSIG``) and
its address space is bounded (:data:`LAW_MEMORY_MAX_BYTES`), so a law that allocates without bound
fails alone. Whatever the law raises is answered as its fault; the host itself carries on.
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
import time
from typing import Any

from controller.api import PlantSpec
from controller.law_wire import call_inputs, encode_line, plain_command, run_delay_s
from protocol.errors import ConfigError

#: Address space the law host may use: a law that allocates without bound fails alone.
LAW_MEMORY_MAX_BYTES = 4 << 30


def _busy_since(t0: float, delay0: float) -> float:
    return time.perf_counter() - t0 - (run_delay_s(os.getpid()) - delay0)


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


def main() -> int:
    """The law host: requests on stdin, replies on the original stdout (prints go to stderr)."""
    _confine()
    out = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)
    sys.stdout = sys.stderr

    def reply(data: dict[str, Any]) -> None:
        out.write(encode_line(data).decode())

    law: Any = None
    state: Any = None
    for text in sys.stdin:
        request = json.loads(text)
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
        m, r = call_inputs(request)
        t0, delay0 = time.perf_counter(), run_delay_s(os.getpid())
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
            reply({"ok": True, "busy_s": busy, **plain_command(result[1])})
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
    sys.exit(main())
