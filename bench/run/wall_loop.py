"""The bench's clock on the wall clock: the nodes are OS processes (or threads) on a real bus.

The steps are those of :class:`bench.run.loop.BenchLoop`; this loop waits by receiving frames from
the bus until a step is over (lockstep, liveness guarded by ``peer_timeout_s`` of wall clock) or
until the step's slot on the wall clock ends (realtime).

On a bus that can gather frames (``hold()`` / ``flush()``, the ``zenoh`` interface) the frames of
a step go out as one batch when the bench starts waiting for the answers: the same frames in the
same order, one sample on the wire instead of four.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from typing import Any

from bench.run.loop import LISTEN_S, BenchLoop, RunAbortError
from protocol import realtime

#: a sync later than this fraction of the period missed its deadline (timing.missed_deadlines)
SYNC_DEADLINE_FRACTION = 0.1
#: a node not heard for this many periods of a realtime run has stalled (the controller's own
#: staleness rule: three periods)
STALL_PERIODS = 3
#: at most this many missed deadlines are listed one by one (all are counted)
MISSES_LISTED = 200


class WallClockLoop(BenchLoop):
    """Drives one run whose nodes answer in their own time (processes, threads, a real rig)."""

    #: the realtime profile in force for this thread (set by the runner under ``--rt``)
    rt: realtime.Applied | None = None

    def run(self) -> int:
        self.deadline_misses: list[dict[str, Any]] = []
        self.deadline_missed = 0
        self._silent: dict[str, tuple[int, float]] = {}  # node -> (step noticed, last heard)
        self.stalls: list[dict[str, Any]] = []
        self._watched_at = self._awake_since = time.perf_counter()
        self.policy = self._policy_in_force()
        self.gc_pacer = (
            realtime.GcPacer() if self.rt is not None and self.mode == "realtime" else None
        )
        if self.gc_pacer is not None:
            self.gc_pacer.start()
        try:
            return super().run()
        finally:
            if self.gc_pacer is not None:
                self.gc_pacer.stop()
            self._end_stalls()

    def _policy_in_force(self) -> dict[str, Any]:
        """What the kernel says each party runs under (the bench's thread, each node)."""
        out: dict[str, Any] = {"bench": realtime.in_force(0)}
        out["bench"]["threads"] = realtime.thread_policies(os.getpid())
        out["bench"]["thread_names"] = realtime.thread_names(os.getpid())
        if self.rt is not None:
            out["bench"]["zenoh_runtime"] = self.rt.zenoh_runtime
            out["bench"]["memory_locked"] = self.rt.memory_locked
            if self.rt.memory_note:
                out["bench"]["memory_note"] = self.rt.memory_note
        for node in self.nodes:
            thread = getattr(node, "_thread", None)
            tid = node.pid or (thread.native_id if thread is not None else None)
            if tid is not None:
                out[node.name] = realtime.in_force(tid)
            if node.pid is not None:
                out[node.name]["threads"] = realtime.thread_policies(node.pid)
                out[node.name]["thread_names"] = realtime.thread_names(node.pid)
        return out

    def _step(self, k: int) -> None:
        hold = getattr(self.bus, "hold", None)
        if hold is not None:
            hold()  # the step's frames leave together, when pump() starts waiting
        try:
            super()._step(k)
        finally:
            self._flush()

    def _flush(self) -> None:
        flush = getattr(self.bus, "flush", None)
        if flush is not None:
            flush()

    def pump(
        self, until: float, done: Callable[[], bool] | None = None, repeat_heartbeat: bool = False
    ) -> None:
        """Send what the step gathered, then receive frames until wall time ``until``
        (perf_counter) or ``done()``."""
        self._flush()
        while not (done is not None and done()):
            now = time.perf_counter()
            if now >= until:
                return
            if repeat_heartbeat and now - self._last_hb_sent >= self.scenario.period_s:
                self.heartbeat("Running")  # a waiting bench repeats its status: timing only
            msg = self.bus.recv(timeout=min(until - now, 0.05))
            if msg is None:
                self.check_nodes()
                continue
            self.on_frame(msg)

    # -- start-up -----------------------------------------------------------------------------

    def listen_for_other_bench(self) -> None:
        """Before sending anything: a bench heartbeat on the channel means another run is on it."""
        deadline = time.perf_counter() + LISTEN_S
        self.pump(deadline, lambda: self.ev.foreign_bench)
        self._refuse_foreign_bench()

    def wait_for_peers(
        self, wanted: set[str], timeout_s: float, ready: Callable[[], str | None] | None = None
    ) -> None:
        """Until each of ``wanted`` sent a heartbeat (and ``ready()`` says nothing is missing)."""
        deadline = time.perf_counter() + timeout_s
        missing: list[str] = sorted(wanted)
        while time.perf_counter() < deadline:
            self.heartbeat("Ready")
            known = wanted <= set(self.ev.peers)  # then listen the whole 0.1 s (preflight)
            self.pump(
                time.perf_counter() + 0.1, None if known else (lambda: wanted <= set(self.ev.peers))
            )
            self.check_nodes()
            missing = self._peers_missing(wanted, ready)
            if not missing:
                return
        raise self._startup_failed(missing, timeout_s)

    # -- waiting for a step -------------------------------------------------------------------

    def _wait_realtime(self, k: int, end: float) -> None:
        # the command first; then the recorder's batch and the collector in the slack
        self.pump(end, lambda: self.ev.last_thrust_step >= k)
        if self.ev.last_thrust_step < k:
            self._missed(k, "command", "no ThrustCmd within its period")
        late_ms = self.clock.jitter_ms.get(k, 0.0)
        if late_ms > SYNC_DEADLINE_FRACTION * self.scenario.period_s * 1e3:
            self._missed(k, "sync", f"BenchSync {late_ms:.3f} ms late")
        self.recorder.step_done(k)
        if self.gc_pacer is not None:
            self.gc_pacer.slack(end - time.perf_counter())
        self.pump(end)
        self._watch_stalls(k)
        self._check_silence()

    def _missed(self, k: int, what: str, text: str) -> None:
        self.deadline_missed += 1
        if len(self.deadline_misses) < MISSES_LISTED:
            self.deadline_misses.append({"step": k, "what": what, "detail": text})

    def _watch_stalls(self, k: int) -> None:
        """A node silent for :data:`STALL_PERIODS` periods is noted; when it is heard again (or
        the run ends) its stall is named (:meth:`_stall_ended`)."""
        now = time.perf_counter()
        limit_s = STALL_PERIODS * self.scenario.period_s
        if now - self._watched_at > limit_s:  # the bench itself did not run (its overrun is
            self._awake_since = now  # named by the sync jitter): nobody else was silent
            self._silent.clear()
        self._watched_at = now
        for node in ("rig", "controller"):
            heard = self.ev.heard_at.get(node)
            if heard is None or self.dead(node):
                continue
            if now - max(heard, self._awake_since) > limit_s:
                self._silent.setdefault(node, (k, heard))
            elif node in self._silent:
                self._stall_ended(node, heard)

    def _stall_ended(self, node: str, heard_again: float | None) -> None:
        noticed, last = self._silent.pop(node)
        t0 = self.clock.t0
        period = self.scenario.period_s
        first = max(0, int((last - t0) / period) + 1)
        until = "the end of the run" if heard_again is None else f"{heard_again - last:.2f} s"
        stall = {
            "node": node,
            "from_step": first,
            "noticed_at_step": noticed,
            "silent_s": None if heard_again is None else round(heard_again - last, 3),
        }
        self.stalls.append(stall)
        if node != "rig":
            return  # a silent controller is the DUT's failure (judged on what it did not send)
        together = "controller" in self._silent and self._silent["controller"][0] <= noticed + 1
        who = (
            "the rig and the controller were both silent (the bus, or both nodes, stalled)"
            if together
            else "the rig was silent (stopped, hung, or its link)"
        )
        text = (
            f"{who} from step {first} (t = {first * period:.2f} s) for {until}: "
            "the realtime run is invalid, not the controller's failure"
        )
        self.problems.append(("error", text))
        self.recorder.event(noticed, text, "ERROR")

    def _end_stalls(self) -> None:
        for node in sorted(self._silent, key=lambda n: n != "rig"):
            if node in self._silent and not self.dead(node):  # a death is named already
                self._stall_ended(node, None)

    def _wait_lockstep(self, k: int) -> None:
        """Until step ``k`` is over. Liveness only: a waiting peer silent for ``peer_timeout_s``
        (a silent controller is the DUT's failure; the bench runs on so the rig's interlock
        shows), or peers that keep talking without ever finishing the step (an error)."""
        started = time.perf_counter()
        timeout = self.peer_timeout_s
        while True:
            now = time.perf_counter()
            self.pump(
                max(started + timeout, now + 0.1),
                lambda: self.ev.step_over(k),
                repeat_heartbeat=True,
            )
            if self.ev.step_over(k):
                return  # the step's own check_nodes() follows at once (BenchLoop._step)
            self.check_nodes()
            now = time.perf_counter()
            waiting = [w for w in self.ev.waiting_for(k) if w in ("rig", "controller")]
            silence = {w: now - self.ev.heard_at.get(w, started) for w in waiting}
            silent = [w for w, s in silence.items() if s >= timeout]
            if silent == ["controller"]:
                self._controller_silent(k, f"{timeout:g} s (--peer-timeout-s)")
                return
            talking = all(s < 2 * self.scenario.period_s + 0.1 for s in silence.values())
            if silent or (now - started >= timeout and talking):
                raise RunAbortError(
                    "error",
                    self._silence_text(k, time.perf_counter(), f"{timeout:g} s (--peer-timeout-s)"),
                )

    def _check_silence(self) -> None:
        now = time.perf_counter()
        for node in ("rig", "controller"):
            heard = self.ev.heard_at.get(node)
            if heard is not None and now - heard > self.peer_timeout_s and not self.dead(node):
                raise RunAbortError(
                    "error",
                    f"the {node} is silent for {now - heard:.1f} s "
                    f"(--peer-timeout-s {self.peer_timeout_s:g})",
                )

    def wait_last_answers(self) -> None:
        """Realtime: the answers to the last step, within one period (timing only)."""
        self.pump(time.perf_counter() + self.scenario.period_s)

    def stop(self) -> None:
        """BenchSync Stop, then let the nodes exit (they do on Stop)."""
        self.ev.stopped = True
        self._send_stop()
        deadline = time.perf_counter() + 3.0
        while time.perf_counter() < deadline and any(n.poll() is None for n in self.nodes):
            self.pump(time.perf_counter() + 0.05)
