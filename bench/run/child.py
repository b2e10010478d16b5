"""``python -m bench.run.child PARENT_PID MODULE [ARGS...]``: run ``MODULE`` as ``python -m`` would,
dying with the bench that started it.

The death signal is set here, in the child, instead of in a ``preexec_fn``: the bench already has
zenoh and rerun threads when it starts its nodes, and code between ``fork`` and ``exec`` is not
safe in a process with threads. If the bench died before the signal was armed, the child exits.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import runpy
import signal
import sys

_PR_SET_PDEATHSIG = 1


def main(argv: list[str]) -> None:
    parent, module, *rest = argv
    if hasattr(os, "sched_setscheduler"):  # a bench under --rt: start-up is not the node's step
        with contextlib.suppress(OSError):  # (the node takes its own priority, --rt)
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    if sys.platform == "linux":
        # SIGKILL, not SIGTERM: with its bench gone a node has nobody to report to, and a clean
        # zenoh shutdown whose peers vanished was seen to hang (an orphan)
        with contextlib.suppress(Exception):
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
    if os.getppid() != int(parent):
        sys.exit(1)  # the bench is already gone
    sys.argv = [module, *rest]
    runpy.run_module(module, run_name="__main__", alter_sys=True)


if __name__ == "__main__":
    main(sys.argv[1:])
