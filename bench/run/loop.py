"""The bench's clock: it sends each step and decides from evidence alone when the step is over.

Each step k the bench sends the soil load (``LoadCmd(k)``, decided from the encoder position of the
latest feedback of a step before k, so identically in every run), the operator set-point,
``BenchSync(k)`` and its heartbeat. Then:

- **lockstep**: it waits until every answer to step k arrived or is proven lost
  (:meth:`bench.run.evidence.Evidence.step_over`). ``BenchSync(k+1)`` says ``Run`` when the bench
  has ``ThrustCmd(k)`` (the rig applies it, waiting for it if needed) and ``RunNoCommand`` when it
  is proven lost or cannot come. While it waits, the bench repeats its heartbeat once per period
  (timing only). Only liveness is guarded by time: a step not over after ``peer_timeout_s`` ends
  the run as an ``error`` that names who did not answer.
- **realtime**: until the next multiple of the period on the wall clock; the latency of every
  command and the jitter of every sync are measured.

How the bench waits is a subclass's: :class:`bench.run.wall_loop.WallClockLoop` receives from a
bus whose nodes answer in their own time (processes, threads, a real rig; liveness on the wall
clock), :class:`bench.run.sync_loop.SyncLoop` runs the in-process switchboard until it is
quiescent (lockstep in one thread; liveness in simulated time).

Length: one class, the steps and the start-up and silence checks both loops share.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import can

from bench.record.columns import StepColumn
from bench.record.recorder import Recorder
from bench.run import nodes as nodes_mod
from bench.run.evidence import Evidence
from bench.scenario.load import Scenario
from protocol import codec
from protocol.node import HeartbeatCounter

POST_FAULT_STEPS = 10
LISTEN_S = 0.5  # before sending anything: longer than any bench's heartbeat period


class RunAbortError(Exception):
    """The run cannot go on; ``outcome`` is ``error``, ``fail`` or ``config-error``."""

    def __init__(self, outcome: str, reason: str) -> None:
        super().__init__(reason)
        self.outcome = outcome
        self.reason = reason


@dataclass
class Clock:
    """Timing figures of the run (wall clock: reported, never deciding a lockstep result)."""

    sync_sent_at: StepColumn = field(default_factory=StepColumn)
    latency_ms: StepColumn = field(default_factory=StepColumn)
    #: the command latency's two parts, as the bench sees them: BenchSync(k) sent to
    #: RigFeedback(k) received (the rig's response), and RigFeedback(k) received to ThrustCmd(k)
    #: received (the controller's response, the hub to the controller and back included)
    rig_response_ms: StepColumn = field(default_factory=StepColumn)
    controller_response_ms: StepColumn = field(default_factory=StepColumn)
    jitter_ms: StepColumn = field(default_factory=StepColumn)
    missed_steps: int = 0
    t0: float = 0.0


class BenchLoop:
    """Drives one run on ``bus``; frames go through ``recorder`` and into ``evidence``. The
    waiting is a subclass's (see the module docstring)."""

    def __init__(
        self,
        scenario: Scenario,
        bus: can.BusABC,
        recorder: Recorder,
        *,
        mode: str,
        nodes: Sequence[nodes_mod.Node],
        peer_timeout_s: float,
        channel: str | None,
        on_step: Callable[[int], None] | None = None,
    ) -> None:
        self.scenario = scenario
        self.bus = bus
        self.recorder = recorder
        self.mode = mode
        self.nodes = list(nodes)
        self.peer_timeout_s = peer_timeout_s
        self.on_step = on_step
        self.tx = codec.Transmitter(recorder.db)
        self.ev = Evidence(steps=scenario.steps)
        n = scenario.steps
        self.clock = Clock(
            sync_sent_at=StepColumn(n),
            latency_ms=StepColumn(n),
            rig_response_ms=StepColumn(n),
            controller_response_ms=StepColumn(n),
            jitter_ms=StepColumn(n),
        )
        self.channel = channel
        self.deaths: list[nodes_mod.Death] = []
        self.problems: list[tuple[str, str]] = []  # (outcome, reason)
        self.notes: list[str] = []  # what happened without judging the DUT
        self.sent = 0
        self.received = 0
        self.stopping = False
        self.ended_early: str | None = None
        self._heartbeat = HeartbeatCounter(recorder.db, "Heartbeat_Bench")
        self.heartbeat_every = 1  # lockstep: steps between two heartbeats (--diag-every)
        self._triggered: dict[int, float] = {}
        self._last_hb_sent = -float("inf")
        self._stamp: Callable[[], float] = time.time  # a frame's timestamp when sent
        self._now: Callable[[], float] = time.perf_counter  # when a frame arrived (evidence)

    # -- bus ----------------------------------------------------------------------------------

    def send(self, name: str, signals: dict[str, Any], sync_step: int | None = None) -> None:
        msg = self.tx.message(name, signals, timestamp=self._stamp())
        msg.channel = self.channel
        self.ev.sent(msg, sync_step)
        self.bus.send(msg)  # the bus gives back what really went out (after injected faults)
        self.sent += 1
        if name == "Heartbeat_Bench":
            self._last_hb_sent = time.perf_counter()

    def heartbeat(self, state: str, reason: str = "None", *, step: int | None = None) -> None:
        """``Heartbeat_Bench`` (:class:`protocol.node.HeartbeatCounter`). With ``step``: only when
        due at that step (docs/hil.md "Frame rates"); without, always (start-up, waits, stop)."""
        hb = self._heartbeat
        mode = "Realtime" if self.mode == "realtime" else "Lockstep"
        if step is not None and not hb.due_at(
            step, mode=mode, period_s=self.scenario.period_s, every=self.heartbeat_every,
            state=state, reason=reason,
        ):  # fmt: skip
            return
        st = self.recorder.receiver.stats
        signals = hb.signals(
            state,
            reason,
            crc_errors=st.crc_errors,
            counter_errors=st.counter_errors,
            rejected=st.rejected,
        )
        self.send("Heartbeat_Bench", signals)

    def on_frame(self, msg: can.Message) -> None:
        decoded = self.recorder.frame(msg)
        if getattr(msg, "is_rx", True) is not False:
            self.received += 1
        self.ev.frame(msg, decoded, self._now())

    def check_nodes(self) -> None:
        if self.stopping:
            return  # after BenchSync Stop, nodes are expected to exit
        for node in self.nodes:
            if self.deaths and any(d.node == node.name for d in self.deaths):
                continue
            code = node.poll()
            if code is None:
                continue
            k = self.ev.step
            self.deaths.append(nodes_mod.Death(node.name, code, k, time.perf_counter()))
            if node.name == "rig":
                self.ev.rig_gone = True
            else:
                self.ev.controller_gone = True
            if code == nodes_mod.EXIT_USAGE:
                line = node.last_line() if hasattr(node, "last_line") else ""
                raise RunAbortError(
                    "config-error",
                    f"the {node.name} refused its input (exit code 2){': ' + line if line else ''}",
                )
            text = (
                f"the {node.name} process died (exit code {code}) at step {k} "
                f"(t = {k * self.scenario.period_s:.2f} s)"
            )
            error = getattr(node, "error", None)  # a node in this process that raised
            if error is not None:
                text += f": it raised {type(error).__name__}: {error}"
            self._dut_lost(text) if node.name == "controller" else self.problems.append(
                ("error", text)
            )
            self.recorder.event(k, text, "ERROR")

    def _dut_lost(self, text: str) -> None:
        """The controller died or fell silent: a fail, unless the scenario expects the rig's
        safe-stop (then losing the controller is how it gets there: a note, not a reason)."""
        if self.scenario.expect.safe_stop:
            self.notes.append(text)
        else:
            self.problems.append(("fail", text))

    def dead(self, name: str) -> bool:
        return bool(self.deaths) and any(d.node == name for d in self.deaths)

    # -- the run ------------------------------------------------------------------------------

    def run(self) -> int:
        """Run every step; returns the last step run."""
        s = self.scenario
        self.clock.t0 = time.perf_counter()
        end_at: int | None = None
        last = -1
        for k in range(s.steps + 1):
            self._step(k)
            last = k
            self._abort_checks()
            if self.on_step is not None:
                self.on_step(k)
            if end_at is None and (
                self.dead("controller") or self.dead("rig") or self.ev.controller_gone
            ):
                end_at = k + POST_FAULT_STEPS
            if end_at is None and self.ev.safe_stop_step is not None:
                end_at = k + POST_FAULT_STEPS  # latched: only an operator re-enables
                self.ended_early = (
                    f"the rig is in safe-stop since step {self.ev.safe_stop_step};"
                    f" the run ended {POST_FAULT_STEPS} steps later"
                )
            if end_at is not None and k >= end_at:
                if self.ended_early is None:
                    self.ended_early = f"a node died or fell silent; the run ended at step {k}"
                break
        return last

    def _abort_checks(self) -> None:
        if self.ev.foreign_bench:
            raise RunAbortError(
                "error", f"another bench sends on the bus {self.channel!r}: the run is invalid"
            )
        if self.ev.rig_fault:
            raise RunAbortError("error", self.ev.rig_fault)

    def _step(self, k: int) -> None:
        s = self.scenario
        ev = self.ev
        ev.step = k
        self.recorder.current_step = k
        t_s = k * s.period_s
        position = (
            ev.position_for_load(k)
            if self.mode == "lockstep"
            else ev.data.position_mm.get(ev.last_feedback_step)
        )
        load = s.load_kN(t_s, position, self._triggered)
        ev.data.load_kN[k] = load
        self.send("LoadCmd", {"LoadEnable": 1, "Step": codec.step16(k), "LoadForce": load})
        self.send(
            "OperatorSetpoint",
            {
                "RunRequest": 1,
                "DesiredSpeed": s.speed_at(t_s),
                "StartPosition": s.trajectory_start_mm,
            },
        )
        now = self._now()
        self.clock.sync_sent_at[k] = now
        realtime = self.mode == "realtime"
        if realtime:
            self.clock.jitter_ms[k] = (now - (self.clock.t0 + t_s)) * 1e3
        command = "Run" if realtime or k == 0 or (k - 1) in ev.data.command else "RunNoCommand"
        self.send(
            "BenchSync",
            {
                "RunMode": "Realtime" if realtime else "Lockstep",
                "SyncCommand": command,
                "Step": k,
                "Period": s.period_s * 1e3,
            },
            sync_step=k,
        )
        self.heartbeat("Running", step=k)
        if realtime:
            self._wait_realtime(k, self.clock.t0 + t_s + s.period_s)
        else:
            self._wait_lockstep(k)
            self.recorder.step_done(k)
        self.check_nodes()
        self._latencies(k)
        if k not in ev.data.command:
            self.clock.missed_steps += 1
        for step, text, level in ev.events:
            self.recorder.event(step, text, level)
        ev.events.clear()

    def _latencies(self, k: int) -> None:
        """The command latency of step ``k`` and its two parts (a part whose frame did not
        come is left out)."""
        clock, ev = self.clock, self.ev
        sent = clock.sync_sent_at.get(k)
        feedback = ev.feedback_at.get(k)
        thrust = ev.thrust_at.get(k)
        if thrust is not None and sent is not None:
            clock.latency_ms[k] = (thrust - sent) * 1e3
        if feedback is not None and sent is not None:
            clock.rig_response_ms[k] = (feedback - sent) * 1e3
        if thrust is not None and feedback is not None and thrust >= feedback:
            clock.controller_response_ms[k] = (thrust - feedback) * 1e3

    # -- how the bench waits (bench.run.wall_loop: the wall clock; bench.run.sync_loop: in-process)

    def listen_for_other_bench(self) -> None:
        """Before sending anything: a bench heartbeat on the channel means another run is on it."""
        raise NotImplementedError

    def wait_for_peers(
        self, wanted: set[str], timeout_s: float, ready: Callable[[], str | None] | None = None
    ) -> None:
        """Until each of ``wanted`` sent a heartbeat (and ``ready()`` says nothing is missing)."""
        raise NotImplementedError

    def _wait_lockstep(self, k: int) -> None:
        """Until step ``k`` is over (or its liveness guard ends the run)."""
        raise NotImplementedError

    def _wait_realtime(self, k: int, end: float) -> None:
        """Realtime: the frames of step ``k`` until wall time ``end`` (perf_counter)."""
        raise NotImplementedError

    def wait_last_answers(self) -> None:
        """The answers to the last step."""

    def stop(self) -> None:
        """BenchSync Stop, then let the nodes exit (they do on Stop)."""
        self._send_stop()

    def _refuse_foreign_bench(self) -> None:
        if self.ev.foreign_bench:
            raise RunAbortError(
                "error",
                f"another bench is running on the bus {self.channel!r} "
                "(its heartbeat was heard before this run sent anything); this run "
                "refuses, so that one goes on undisturbed: use another channel",
            )

    def _peers_missing(self, wanted: set[str], ready: Callable[[], str | None] | None) -> list[str]:
        """Start-up, after a round of listening: what is still missing (nothing: ready).
        :raises RunAbortError: another bench started on the bus, or a node died."""
        if self.ev.foreign_bench:
            raise RunAbortError("error", f"another bench started on the bus {self.channel!r}")
        if self.deaths:
            raise RunAbortError(*(self.problems or [("fail", self.notes[0])])[0])
        missing = [f"a heartbeat of the {n}" for n in sorted(wanted - set(self.ev.peers))]
        if not missing and ready is not None:
            why = ready()
            missing = [why] if why else []
        return missing

    @staticmethod
    def _startup_failed(missing: Sequence[str], timeout_s: float) -> RunAbortError:
        return RunAbortError(
            "error",
            f"start-up: still missing {'; '.join(missing)} after {timeout_s:g} s "
            "(--startup-timeout-s)",
        )

    def _controller_silent(self, k: int, waited: str) -> None:
        """The controller did not answer step ``k`` for ``waited``: the DUT's failure (the bench
        runs on so that the rig's interlock shows)."""
        self.ev.controller_gone = True
        text = f"the controller stopped answering at step {k}: no frame for {waited}"
        self._dut_lost(text)
        self.recorder.event(k, text, "ERROR")

    def _silence_text(self, k: int, now: float, within: str) -> str:
        parts = []
        for who in self.ev.waiting_for(k):
            heard = self.ev.heard_at.get(who)
            last = "never heard" if heard is None else f"last frame {now - heard:.1f} s ago"
            parts.append(f"{who} ({last})")
        return f"no answer to step {k} within {within} from: {', '.join(parts)}"

    def _send_stop(self) -> None:
        self.stopping = True
        if self.sent == 0 and self.ev.foreign_bench:
            return  # refused before sending anything: a Stop would end the other bench's run
        for _ in range(2):
            self.send(
                "BenchSync",
                {
                    "RunMode": "Lockstep",
                    "SyncCommand": "Stop",
                    "Step": self.ev.step + 1,
                    "Period": self.scenario.period_s * 1e3,
                },
            )
        self.heartbeat("Ready", "Stopped")
