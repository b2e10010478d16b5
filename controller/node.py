"""The controller's CAN node: set-points and feedback in, thrust command and diagnostics out.

:class:`ControllerNode` holds all the logic and never touches a bus: ``on_frame(msg, now_s)``
returns the frames to send, ``on_idle(now_s)`` the frames due when time passed (it satisfies
:class:`protocol.node.Node` and runs under :func:`protocol.node.serve`). Frames are encoded and
decoded only through :mod:`protocol.codec`; DBC units on the wire (mm, mm/s, MPa, kN), SI inside.

Protocol (docs/hil.md "Lockstep"):

* ``OperatorSetpoint``: ``RunRequest`` 1 starts a run at the next ``RigFeedback`` (t0 = its
  step time, x_d(t0) = ``StartPosition``); ``DesiredSpeed`` applies from the next step on
  (smoothed, :mod:`controller.trajectory`); ``RunRequest`` 0 stops commanding (Ready).
* ``RigFeedback(k)`` -> ``ThrustCmd(k)`` (enable 1, pressure, group mask), then on steps with
  k % ``diag_every`` == 0 the six ``ControllerDiag`` frames (:mod:`controller.frames`).
  While not running it answers ``ThrustCmd`` enable 0, pressure 0, so that a lockstep bench keeps
  its clock and the rig stays disabled.
* ``BenchSync(k)`` -> ``Heartbeat_Controller`` every ``diag_every`` steps in lockstep, every DBC
  cycle time in realtime, at once on a new state or reason (docs/hil.md "Frame rates"); before the
  first sync, and when syncs stop, ``on_idle`` sends it on the wall clock.
* Lockstep evidence: a ``RigPressures(k)`` or ``Status_Rig`` "answered k" without ``RigFeedback(k)``
  proves that feedback lost (frames of one sender keep their order): the node marks step k
  answered without a command and says so in ``Status_Controller`` at once. While it waits for the
  next feedback it repeats ``Status_Controller`` (the last step it answered) once per period of
  wall clock; repeats change timing, never a control frame.

Safety:

* Feedback stale: at ``BenchSync(k)`` with no ``RigFeedback`` since step j and (k - 1) - j >= 3
  (three periods missed, the rig's own watchdog rule), or in realtime 3 periods of wall clock,
  the node stops commanding and reports ``Fault``/``FeedbackStale``.
* Rig safe-stop: ``RigState`` SafeStop or Fault while the node commands (after at least one
  enabled command of this run) -> ``SafeStop``/``RigSafeStop``; it answers enable 0 from then on.
* Both latch: commanding resumes only after the operator sends ``RunRequest`` 0 and then 1 (the
  0 also arms the rig's own re-enable, which needs ThrustEnable 0 then 1). The run then restarts
  from the operator's current ``StartPosition`` and speed, with fresh law and estimator states.
* A law that raises or returns a non-finite thrust: ``Fault``/``InternalError``, same latch.

Length: one class whose handlers share the node's state (~370 lines); the frames it builds are
in :mod:`controller.frames`, the law and the sandbox in their own modules.
"""

from __future__ import annotations

import logging
import math
from typing import Any

import can

from controller.frames import ControllerFrames
from controller.loop import ControlLoop, LoopState, StepOutput
from protocol import codec
from protocol.node import (
    check_every,
    frame_ids,
    serve,
)

LOG = logging.getLogger(__name__)

STALE_PERIODS = 3
RECEIVES = (
    "BenchSync",
    "RigFeedback",
    "RigPressures",
    "OperatorSetpoint",
    "Heartbeat_Rig",
    "Heartbeat_Bench",
    "Status_Rig",
)
_MM = 1e-3


def full_step(step16: int, reference: int) -> int:
    """The full step nearest ``reference`` whose 16-bit wire form is ``step16``."""
    return codec.nearest_step(step16, reference)


#: The one serve loop (kept under its older name).
run = serve


class ControllerNode:
    """The controller as a CAN node (no bus inside; see the module docstring).

    :param loop: the control loop (law, estimator, trajectory, force-to-pressure).
    :param group_mask: ThrustCmd.GroupMask (lab 1, machine 15).
    :param period_s: period until a BenchSync tells otherwise.
    :param diag_every: ``ControllerDiag`` on steps k with k % diag_every == 0; in lockstep also the
        heartbeat interval in steps (docs/hil.md "Frame rates").
    """

    name = "controller"

    def __init__(
        self,
        loop: ControlLoop,
        group_mask: int,
        *,
        period_s: float = 0.08,
        db: codec.ProtocolDatabase | None = None,
        diag_every: int = 1,
    ) -> None:
        self.loop = loop
        self.diag_every = check_every("diag_every", diag_every)
        self.group_mask = int(group_mask)
        self.db = db or codec.load()
        self.frames = ControllerFrames(self.db)
        self.tx = self.frames.tx
        self.rx = codec.Receiver(self.db, names=RECEIVES)
        self.receives = frame_ids(self.db, RECEIVES)
        self.period_s = float(period_s)
        self.state = "Init"
        self.reason = "Startup"
        self.mode = "Lockstep"
        self.stopped = False  # a BenchSync Stop arrived
        self.last_error = ""
        # operator
        self.run_request = False
        self.require_release = False  # after a latch: RunRequest must go to 0 first
        self.desired_speed_m_per_s: float | None = None
        self.start_position_m: float | None = None
        # clock and feedback
        self.sync_step: int | None = None
        self.last_feedback_step: int | None = None
        self.last_feedback_wall_s: float | None = None
        self.last_sync_wall_s: float | None = None
        self._hb = self.frames.heartbeat
        self.rejected_extra = 0
        # the run
        self.loop_state: LoopState | None = None
        self.enabled_steps = 0
        self.last_output: StepOutput | None = None
        self.rig_state = "Init"
        self._held_feedback: tuple[dict[str, Any], float] | None = None
        self.answered: int | None = None  # the last step answered in this run
        self._last_status_wall_s = -math.inf

    # ---- public -------------------------------------------------------------------------------

    @property
    def running(self) -> bool:
        return self.state == "Running"

    def on_frame(self, msg: can.Message, now_s: float) -> list[can.Message]:
        """Handle one received frame at wall time ``now_s`` (monotonic s); frames to send."""
        decoded = self.rx.accept(msg)
        if decoded is None:
            return []
        sig = decoded.signals
        if decoded.name == "BenchSync":
            return self._on_sync(sig, now_s)
        if decoded.name == "RigFeedback":
            return self._on_feedback(sig, now_s)
        if decoded.name == "OperatorSetpoint":
            self._on_setpoint(sig)
        elif decoded.name == "RigPressures" or (
            decoded.name == "Status_Rig" and int(sig["Answered"]) == 1
        ):
            return self._on_rig_answered(int(sig["Step"]), now_s)
        return []

    def _on_rig_answered(self, step16: int, now_s: float) -> list[can.Message]:
        """The rig says it answered step j: without RigFeedback(j) here, that feedback is lost."""
        reference = self.answered if self.answered is not None else self.sync_step
        if reference is None:
            return []
        j = full_step(step16, reference)
        held = self._held_feedback
        if held is not None and full_step(int(held[0]["Step"]), reference) >= j:
            return []  # it arrived before its sync: not lost
        if (self.answered is not None and j <= self.answered) or (
            self.last_feedback_step is not None and j <= self.last_feedback_step
        ):
            return []
        if self.sync_step is not None and j > self.sync_step + 1:
            return []  # a step this node has not seen synced: nothing to prove yet
        self.answered = j
        return [self.status(now_s)]

    def status(self, now_s: float) -> can.Message:
        """``Status_Controller``: the last step this node answered in the run."""
        self._last_status_wall_s = now_s
        return self.frames.status(self.state, self.answered)

    def close(self) -> None:
        """End what the node owns outside this process (a user's law host); idempotent."""
        close = getattr(self.loop.law, "close", None)
        if callable(close):
            close()

    @property
    def clipped_diagnostics(self) -> int:
        """Diagnostic values clipped into their DBC range."""
        return self.frames.clipped

    def poll(self, now_s: float) -> list[can.Message]:
        """The older name of :meth:`on_idle`."""
        return self.on_idle(now_s)

    def on_idle(self, now_s: float) -> list[can.Message]:
        """Wall-clock duties: the heartbeat while no BenchSync drives it, realtime staleness."""
        if self.state == "Init":
            self._set("Ready", "None")
        out: list[can.Message] = []
        if (
            self.running
            and self.mode == "Realtime"
            and self.last_feedback_wall_s is not None
            and now_s - self.last_feedback_wall_s > STALE_PERIODS * self.period_s
        ):
            self._latch(
                "Fault",
                "FeedbackStale",
                f"no RigFeedback for {now_s - self.last_feedback_wall_s:.3f} s (realtime)",
            )
        sync_quiet = (
            self.last_sync_wall_s is None or now_s - self.last_sync_wall_s > 1.5 * self.period_s
        )
        if sync_quiet and now_s - self._hb.sent_wall_s >= self.period_s:
            out.append(self._heartbeat(now_s))
        if (
            self.mode == "Lockstep"
            and self.answered is not None
            and now_s - self._last_status_wall_s >= self.period_s
        ):
            out.append(self.status(now_s))  # waiting: repeat the proof (timing only)
        return out

    # ---- handlers -----------------------------------------------------------------------------

    def _on_setpoint(self, sig: dict[str, Any]) -> None:
        self.desired_speed_m_per_s = float(sig["DesiredSpeed"]) * _MM
        self.start_position_m = float(sig["StartPosition"]) * _MM
        request = int(sig["RunRequest"]) == 1
        self.run_request = request
        if not request:
            self.require_release = False  # the operator acknowledged: a later 1 restarts
            if self.state in ("Running", "SafeStop", "Fault"):
                self._end_run("Ready", "None")

    def _on_sync(self, sig: dict[str, Any], now_s: float) -> list[can.Message]:
        if self.state == "Init":
            self._set("Ready", "None")
        self.last_sync_wall_s = now_s
        if sig["SyncCommand"] == "Stop":
            self.stopped = True
            self.sync_step = self.last_feedback_step = None  # a new run may count from 0 again
            self.answered = None
            self._held_feedback = None
            if self.state != "Fault":
                self._end_run("Ready", "Stopped")
            return [self._heartbeat(now_s)]
        self.stopped = False
        self.mode = str(sig["RunMode"])
        self.period_s = float(sig["Period"]) * 1e-3
        k = int(sig["Step"])
        if self.sync_step is not None and k <= self.sync_step:
            self.rejected_extra += 1  # a sync for a step already seen
            return []
        self.sync_step = k
        if self.running:
            last = self.last_feedback_step if self.last_feedback_step is not None else k - 1
            if (k - 1) - last >= STALE_PERIODS:
                self._latch(
                    "Fault", "FeedbackStale", f"no RigFeedback since step {last} at BenchSync({k})"
                )
        due = self._hb.due_at(
            k, mode=self.mode, period_s=self.period_s, every=self.diag_every,
            state=self.state, reason=self.reason,
        )  # fmt: skip
        out = [self._heartbeat(now_s)] if due else []
        held, self._held_feedback = self._held_feedback, None
        if held is not None:  # a RigFeedback that overtook this sync
            out += self._on_feedback(*held)
        return out

    def _on_feedback(self, sig: dict[str, Any], now_s: float) -> list[can.Message]:
        reference = self.sync_step if self.sync_step is not None else int(sig["Step"])
        k = full_step(int(sig["Step"]), reference)
        if self.sync_step is not None and (
            (self.last_feedback_step is not None and k <= self.last_feedback_step)
            or (self.answered is not None and k <= self.answered)
        ):
            self.rejected_extra += 1  # old or repeated feedback, or one already proven lost
            return []
        if self.sync_step is not None and k > self.sync_step + 1:
            self.rejected_extra += 1  # feedback for a step not synced yet
            return []
        if self.sync_step is None or k == self.sync_step + 1:
            # Frames of different senders are not ordered with respect to each other (zenoh, a
            # CAN gateway): RigFeedback(k) may overtake the BenchSync(k) it answers. Answer it
            # when that sync arrives: the bench sends the operator set-point for step k before
            # BenchSync(k), so the answer then uses the right set-point, as on an ordered bus.
            self._held_feedback = (sig, now_s)
            return []
        self.last_feedback_step = k
        self.answered = k
        self._last_status_wall_s = now_s  # the answer itself is the freshest proof
        self.last_feedback_wall_s = now_s
        self.rig_state = str(sig["RigState"])
        if self.state == "Init":
            self._set("Ready", "None")
        t_s = k * self.period_s
        if self.running and self.rig_state in ("SafeStop", "Fault") and self.enabled_steps > 0:
            self._latch("SafeStop", "RigSafeStop", f"the rig reports {self.rig_state} at step {k}")
        if (
            not self.running
            and self.run_request
            and not self.require_release
            and self.state in ("Ready", "Init")
            and self.start_position_m is not None
            and self.desired_speed_m_per_s is not None
        ):
            self.loop_state = self.loop.start(
                t_s, self.start_position_m, self.desired_speed_m_per_s
            )
            self.enabled_steps = 0
            self._set("Running", "None")
        if not self.running or self.loop_state is None:
            return [self._thrust(k, enable=False, pressure_Pa=0.0)]
        position_m = float(sig["EncoderPosition"]) * _MM
        try:
            state = self.loop_state
            if self.desired_speed_m_per_s is not None:
                state = self.loop.set_speed(state, t_s, self.desired_speed_m_per_s)
            state, out = self.loop.step(state, t_s, position_m)
        except Exception as err:  # a law's bug must stop the thrust, never the node
            LOG.error("control step failed at step %d: %s: %s", k, type(err).__name__, err)
            LOG.debug("the failed control step", exc_info=True)
            self._latch(
                "Fault",
                getattr(err, "node_reason", "InternalError"),
                f"{type(err).__name__}: {err}",
            )
            return [self._thrust(k, enable=False, pressure_Pa=0.0)]
        self.loop_state = state
        self.last_output = out
        self.enabled_steps += 1
        frames = [self._thrust(k, enable=True, pressure_Pa=out.pressure_Pa)]
        if k % self.diag_every == 0:
            frames += self.frames.diagnostics(out, k)
        return frames

    # ---- state --------------------------------------------------------------------------------

    def _set(self, state: str, reason: str) -> None:
        self.state, self.reason = state, reason

    def _end_run(self, state: str, reason: str) -> None:
        self.loop_state = None
        self._set(state, reason)

    def _latch(self, state: str, reason: str, why: str) -> None:
        LOG.warning("controller stops commanding: %s (%s)", reason, why)
        self.last_error = why
        self.require_release = True
        self._end_run(state, reason)

    # ---- frames -------------------------------------------------------------------------------

    def _thrust(self, k: int, *, enable: bool, pressure_Pa: float) -> can.Message:
        return self.frames.thrust(
            k, enable=enable, pressure_Pa=pressure_Pa, group_mask=self.group_mask
        )

    def _heartbeat(self, now_s: float) -> can.Message:
        return self._hb.message_for(
            self.tx,
            self.state,
            self.reason,
            self.rx.stats,
            now_s,
            rejected_extra=self.rejected_extra,
        )
