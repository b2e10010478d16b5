"""The bench's clock on the wall clock: the nodes are OS processes (or threads) on a real bus.

The steps are those of :class:`bench.run.loop.BenchLoop`; this loop waits by receiving frames from
the bus until a step is over (lockstep, liveness guarded by ``peer_timeout_s`` of wall clock) or
until the step's slot on the wall clock ends (realtime).

On a bus that can gather frames (``hold()`` / ``flush()``, the ``zenoh`` interface) the frames of
a step go out as one batch when the bench starts waiting for the answers: the same frames in the
same order, one sample on the wire instead of four.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from bench.run.loop import LISTEN_S, BenchLoop, RunAbortError


class WallClockLoop(BenchLoop):
    """Drives one run whose nodes answer in their own time (processes, threads, a real rig)."""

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
        # the command first; then the recorder's batch in the slack of the period
        self.pump(end, lambda: self.ev.last_thrust_step >= k)
        self.recorder.step_done(k)
        self.pump(end)
        self._check_silence()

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
        self._send_stop()
        deadline = time.perf_counter() + 3.0
        while time.perf_counter() < deadline and any(n.poll() is None for n in self.nodes):
            self.pump(time.perf_counter() + 0.05)
