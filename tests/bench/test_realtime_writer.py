"""The recorder's writer thread under the realtime profile: behind every step, ahead of the
machine's ordinary processes (a busy process that preempts it while it holds the GIL stalls
the step's thread), and the interpreter's switch interval short while the profile is in force."""

from __future__ import annotations

import os
import sys
import threading
from typing import Any

import pytest

from bench.record.recorder import Writer
from protocol import realtime

needs_rt = pytest.mark.skipif(
    realtime.missing_privilege() is not None, reason=f"{realtime.missing_privilege()}"
)


@needs_rt
def test_the_writer_thread_runs_behind_the_steps_at_the_highest_nice() -> None:
    seen: dict[str, Any] = {}
    before = sys.getswitchinterval()

    def look() -> None:
        seen["policy"] = realtime.in_force(0)["policy"]
        seen["nice"] = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())

    with realtime.applied(realtime.RealtimeProfile(realtime.CONTROLLER_PRIORITY)) as done:
        assert done is not None and done.switch_interval_s == realtime.SWITCH_INTERVAL_S
        assert sys.getswitchinterval() == pytest.approx(realtime.SWITCH_INTERVAL_S)
        writer = Writer(threaded=True)  # its thread starts from this real-time one
        try:
            writer.submit("rerun", look)
        finally:
            writer.close()
    assert seen == {"policy": "SCHED_OTHER", "nice": realtime.WRITER_NICE}
    assert sys.getswitchinterval() == before


def test_a_writer_outside_the_profile_keeps_its_nice() -> None:
    seen: dict[str, int] = {}
    writer = Writer(threaded=True)
    try:
        writer.submit(
            "rerun",
            lambda: seen.update(nice=os.getpriority(os.PRIO_PROCESS, threading.get_native_id())),
        )
    finally:
        writer.close()
    assert seen["nice"] == os.getpriority(os.PRIO_PROCESS, 0)
