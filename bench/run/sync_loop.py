"""The bench's lockstep clock in one thread, on the switchboard of :mod:`bench.run.inprocess`.

The steps are those of :class:`bench.run.loop.BenchLoop`; only the waiting differs. Where the
wall-clock loop receives frames until a step is over, this one runs the switchboard until it is
quiescent (every frame sent has been delivered and answered). When the step is still not over (a
frame was lost, a node holds a sync for a command that cannot come), an *idle round* lets one period
of simulated time pass: the bench repeats its heartbeat, every node's ``on_idle`` sends its status
repeats, and the switchboard runs again. Liveness: a step not over after ``peer_timeout_s`` of such
simulated waiting ends the run as an ``error`` naming who is waiting (a silent controller is the
DUT's failure instead, as in the wall-clock loop). Nothing here reads the wall clock.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import can

from bench.record.recorder import Recorder
from bench.run.inprocess import Switchboard, SyncNode
from bench.run.loop import BenchLoop, RunAbortError
from bench.scenario.load import Scenario


class SyncLoop(BenchLoop):
    """Drives one lockstep run on ``board``; ``bus`` is the bench's port on it."""

    def __init__(
        self,
        scenario: Scenario,
        bus: can.BusABC,
        recorder: Recorder,
        *,
        board: Switchboard,
        nodes: Sequence[SyncNode],
        peer_timeout_s: float,
        channel: str | None,
        on_step: Callable[[int], None] | None = None,
    ) -> None:
        super().__init__(
            scenario,
            bus,
            recorder,
            mode="lockstep",
            nodes=nodes,
            peer_timeout_s=peer_timeout_s,
            channel=channel,
            on_step=on_step,
        )
        self.board = board
        self._stamp = self._now = self._simulated
        self.idle_rounds = 0  # in the whole run
        self._record = recorder.frame
        self._evidence = self.ev.frame
        board.set_handler("bench", self.on_frame)

    def _simulated(self) -> float:
        return self.board.now_s

    def on_frame(self, msg: can.Message) -> None:
        decoded = self._record(msg)
        if msg.is_rx:
            self.received += 1
        self._evidence(msg, decoded, self.board.now_s)

    def _rounds(self, timeout_s: float) -> int:
        return max(3, math.ceil(timeout_s / self.scenario.period_s - 1e-9))

    def _settle(self) -> None:
        """Deliver everything sent (and what the tap brought) until quiescent."""
        self.board.drain_tap()
        self.board.run()
        self.check_nodes()

    def _idle_round(self, state: str) -> None:
        self.idle_rounds += 1
        self.board.now_s += self.scenario.period_s
        self.heartbeat(state)  # a waiting bench repeats its status once a period: timing only
        for node in self.nodes:
            if isinstance(node, SyncNode):
                node.idle(self.board.now_s)
        self._settle()

    # -- start-up -----------------------------------------------------------------------------

    def listen_for_other_bench(self) -> None:
        self._settle()
        self._refuse_foreign_bench()

    def wait_for_peers(
        self, wanted: set[str], timeout_s: float, ready: Callable[[], str | None] | None = None
    ) -> None:
        missing: list[str] = sorted(wanted)
        rounds = self._rounds(timeout_s)
        for i in range(rounds + 1):
            if i:
                self._idle_round("Ready")
            else:
                self.heartbeat("Ready")
                self._settle()
            missing = self._peers_missing(wanted, ready)
            if not missing:
                return
        raise self._startup_failed(missing, timeout_s)  # simulated waiting: ``rounds`` rounds

    # -- the run ------------------------------------------------------------------------------

    def _step(self, k: int) -> None:
        super()._step(k)
        for figures in (  # no wall clock here: no command latency to report
            self.clock.latency_ms,
            self.clock.rig_response_ms,
            self.clock.controller_response_ms,
        ):
            figures.pop(k, None)

    def _wait_lockstep(self, k: int) -> None:
        """Until step ``k`` is over; see the module docstring for the idle rounds."""
        self._settle()
        ev = self.ev
        if ev.step_over(k):
            return
        started = self.board.now_s
        rounds = self._rounds(self.peer_timeout_s)
        for _ in range(rounds):
            self._idle_round("Running")
            if ev.step_over(k):
                return
        now = self.board.now_s
        waiting = [w for w in ev.waiting_for(k) if w in ("rig", "controller")]
        silent = [w for w in waiting if now - ev.heard_at.get(w, started) >= self.peer_timeout_s]
        if silent == ["controller"]:
            self._controller_silent(
                k, f"{self.peer_timeout_s:g} s of simulated waiting (--peer-timeout-s)"
            )
            return
        within = (
            f"{self.peer_timeout_s:g} s of simulated waiting "
            f"({rounds} idle rounds, --peer-timeout-s)"
        )
        raise RunAbortError("error", self._silence_text(k, now, within))

    def wait_last_answers(self) -> None:
        self._settle()

    def stop(self) -> None:
        """BenchSync Stop; the nodes that exit on it are done once it is delivered."""
        self._send_stop()
        self._settle()
