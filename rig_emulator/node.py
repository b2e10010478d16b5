"""The rig's CAN node: frames in, plant stepped on BenchSync, sensor and truth frames out.

:class:`RigNode` holds the frame dispatch and never touches a bus (``on_frame(msg, now_s)`` returns
the frames to send); it satisfies :class:`protocol.node.Node` and runs under
:func:`protocol.node.serve`. Frames are encoded and decoded only through :mod:`protocol.codec`;
values are in DBC units on the wire and SI inside. The schedule of commands and loads is
:mod:`rig_emulator.schedule`, the SafeStop latch and the watchdogs :mod:`rig_emulator.safety`.

Timing (docs/hil.md "Lockstep"): on ``BenchSync(k)`` (Run) the plant advances to t_k = k*Period with
the commands received. In lockstep, ``SyncCommand`` Run says the bench has ``ThrustCmd(k-1)``:
if it has not reached the rig yet (frames of different senders are not ordered with respect to each
other on zenoh or behind a gateway), the rig holds the sync until that command arrives, or until a
later frame of the controller (its diagnostics or its ``Status_Controller``) proves it lost.
``RunNoCommand`` says no command answers step k-1: the rig advances at once. No wall-clock
threshold decides anything: while it waits for the next sync the rig repeats its
``Status_Rig`` (the last step it answered) with its idle heartbeat, which changes timing only.

Frame rates (docs/hil.md "Frame rates"): ``RigFeedback`` and ``RigPressures`` every step,
``RigTruth`` on steps k with k % ``diag_every`` == 0, ``Heartbeat_Rig`` every ``diag_every`` steps
in lockstep (every DBC cycle time in realtime) and at once when its state or reason changes.

Safety (:mod:`rig_emulator.safety`): no valid ThrustCmd for 3 periods, or no controller heartbeat
for 3 heartbeat intervals, latches SafeStop; only ThrustEnable 0 then 1 releases it. Frames failing
E2E, for an old or future step, or out of range are dropped and counted in Heartbeat_Rig.

Length: one class, the frame dispatch, whose handlers share the node's state (~370 lines); the
safety latch, the schedule, the sync hold, the frames and the plant drive are each a module.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from typing import Any

import can
import numpy as np

from protocol import codec
from protocol.node import check_every, frame_ids, heartbeat_interval_steps, serve
from rig_emulator import sensors
from rig_emulator.drive import advance_to
from rig_emulator.frames import RigFrames
from rig_emulator.hold import SyncHold, answered_step
from rig_emulator.params import RigParams
from rig_emulator.plant import PlantState, initial_state, with_time
from rig_emulator.plant_faults import RigFaults
from rig_emulator.safety import WATCHDOG_PERIODS, SafetyLatch
from rig_emulator.schedule import Command, RunClock, Schedule, thrust_refusal

LOG = logging.getLogger(__name__)

__all__ = ["COMMAND_STALE_STEPS", "WATCHDOG_PERIODS", "RigNode", "run", "serve"]

COMMAND_STALE_STEPS = 16  # a command older than this is implausible (the watchdog trips at 3)
_RECEIVES = (
    "BenchSync",
    "ThrustCmd",
    "LoadCmd",
    "Heartbeat_Controller",
    "ControllerDiag",
    "Status_Controller",
)

#: The one serve loop (kept under its older name).
run = serve


class RigNode:
    """The emulated rig as a CAN node (no bus inside; see the module docstring).

    :param params: the rig.
    :param start_position_m: initial position (default: the rig's ``start_position_m``).
    :param latency_s: lockstep command latency (a command for step j applies from t_j + latency).
    :param seed: seed of the gauge noise and of the fault injection.
    :param faults: rig-side fault injection (default: none).
    :param heartbeat_period_s: wall-clock period of the heartbeat and status while no BenchSync
        arrives (timing only: a repeat never changes a control frame; default: the DBC cycle time).
    :param diag_every: ``RigTruth`` on steps k with k % diag_every == 0; in lockstep also the
        heartbeat interval in steps (for the rig's own and for the controller's, which its
        watchdog expects).
    """

    name = "rig"

    def __init__(
        self,
        params: RigParams,
        *,
        start_position_m: float | None = None,
        latency_s: float = 0.0,
        seed: int | None = None,
        faults: RigFaults | None = None,
        db: codec.ProtocolDatabase | None = None,
        heartbeat_period_s: float | None = None,
        diag_every: int = 1,
    ) -> None:
        if not (latency_s >= 0.0 and math.isfinite(latency_s)):
            from protocol.errors import ConfigError

            raise ConfigError(f"latency_s: expected a finite value >= 0, got {latency_s!r}")
        check_every("diag_every", diag_every)
        self.params = params
        self.db = db or codec.load()
        self.rx = codec.Receiver(self.db, names=_RECEIVES)
        self.rx.plausible["ThrustCmd"] = self._command_step_plausible
        self.receives = frame_ids(self.db, _RECEIVES)
        x0 = params.start_position_m if start_position_m is None else start_position_m
        self.plant: PlantState = initial_state(params, x0)
        self.latency_s = float(latency_s)
        self.diag_every = diag_every
        self.rng = np.random.default_rng(seed)
        self.faults = faults or RigFaults()
        self.fault_state = self.faults.start(seed)
        if heartbeat_period_s is None:
            cycle_ms = self.db.info["Heartbeat_Rig"].cycle_time_ms
            heartbeat_period_s = cycle_ms * 1e-3 if cycle_ms else 0.08
        self.heartbeat_period_s = heartbeat_period_s
        self.state = "Init"
        self.reason = "Startup"
        self.mode = "Lockstep"
        self.period_s = 0.08
        self.k_last: int | None = None
        self.t_last_s = 0.0
        self.sync_wall_s = 0.0
        self.cmd_step = -1  # step of the last valid ThrustCmd
        self.rejected_extra = 0  # old / future step, bad group mask (the codec counts the rest)
        self.stopped = False  # a BenchSync Stop has arrived
        self.sync_count = 0
        self.last_error = ""
        self.last_rejected = ""
        self.safety = SafetyLatch()
        self.schedule = Schedule(self._safe_command(0.0), self.latency_s)
        self._thrust_active = False
        self.frames = RigFrames(self.db)
        self.tx = self.frames.tx
        self.hold = SyncHold()  # lockstep: a sync waits for the answer to the step before
        self._encoder_mm: float | None = None  # the last encoder reading sent

    @property
    def hb_step(self) -> int:
        """BenchSync step at which the controller's last heartbeat arrived."""
        return self.safety.hb_step

    def _safe_command(self, t_s: float) -> Command:
        p = self.params
        return Command(t_s, p.thrust_pressure_safe_Pa, p.all_groups_mask, False)

    # ---- public -------------------------------------------------------------------------------

    def _command_step_plausible(self, signals: Mapping[str, Any]) -> bool:
        """A command is for a step this rig has run, not ahead of it nor long stale: a garbage
        frame that passed the CRC by chance is dropped before it moves the alive counter."""
        if self.k_last is None:
            return True
        j = codec.nearest_step(int(signals["Step"]), self.k_last)
        return self.k_last - COMMAND_STALE_STEPS <= j <= self.k_last

    @property
    def running(self) -> bool:
        return self.state in ("Running", "SafeStop")

    def on_frame(self, msg: can.Message, now_s: float) -> list[can.Message]:
        """Handle one received frame at wall time ``now_s`` (s, monotonic); frames to send."""
        decoded = self.rx.accept(msg)
        if decoded is None:
            return []
        try:
            name, sig = decoded.name, decoded.signals
            if name == "BenchSync":
                if self.hold.should_hold(sig, self.running, self.k_last):
                    out = self._release_held(now_s)
                    self.hold.held = (sig, now_s)
                    return out
                return self._release_held(now_s) + self._on_sync(sig, now_s)
            if name in ("ThrustCmd", "ControllerDiag", "Status_Controller"):
                # frames of one sender keep their order: ThrustCmd(j) (even rejected), the
                # diagnostics of step j or the status "answered j" prove step j answered
                if self.k_last is not None:
                    self.hold.note(answered_step(name, sig, self.k_last), self.k_last)
                if name == "ThrustCmd":
                    self._on_thrust(sig, now_s)
                return self._release_held(now_s) if self.hold.releasable() else []
            if name == "LoadCmd":
                self._on_load(sig, now_s)
            elif name == "Heartbeat_Controller":
                self.safety.hb_step = self.k_last if self.k_last is not None else -1
            return []
        except Exception as err:  # a bug must not kill the node silently: report Fault
            LOG.exception("rig node internal error")
            self.state = "Fault"
            self.reason = "InternalError"
            self.last_error = f"{type(err).__name__}: {err}"
            return [self._heartbeat(now_s)]

    def _release_held(self, now_s: float) -> list[can.Message]:
        sig = self.hold.take()
        return [] if sig is None else self._on_sync(sig, now_s)

    def on_idle(self, now_s: float) -> list[can.Message]:
        """Called when nothing arrived for a while: the heartbeat and the status (the last step
        answered) once per heartbeat period. Timing only: nothing here changes the plant."""
        if self.state == "Init":
            self.state = "Ready"
        if now_s - self.frames.heartbeat.sent_wall_s >= self.heartbeat_period_s:
            return [self._heartbeat(now_s), self.status()]
        return []

    def status(self) -> can.Message:
        """``Status_Rig``: the last step answered in this run, and the encoder position."""
        if self._encoder_mm is None:
            self._encoder_mm = (
                sensors.encoder_count(self.params, self.plant.position_m)
                * self.params.encoder_resolution_m
                * 1e3
            )
        answered = self.k_last if self.running else None
        return self.frames.status(self.state, answered, self._encoder_mm)

    # ---- handlers -----------------------------------------------------------------------------

    def _on_sync(self, sig: dict[str, Any], now_s: float) -> list[can.Message]:
        if sig["SyncCommand"] == "Stop":
            if self.state != "Fault":
                self.state = "Ready"
                self.reason = "Stopped"
            self.stopped = True
            self._thrust_active = False
            return [self._heartbeat(now_s)]
        if self.state == "Fault":
            return [self._heartbeat(now_s)]
        k = int(sig["Step"])
        period = float(sig["Period"]) * 1e-3
        self.mode = str(sig["RunMode"])
        if not self.running:
            self._start_run(k, period)
        else:
            assert self.k_last is not None
            if k <= self.k_last:
                self._reject(f"BenchSync({k}) for a step already done (last {self.k_last})")
                return []
            self.period_s = period
            self.safety.heartbeat_interval_steps = self._heartbeat_interval("Heartbeat_Controller")
            t_k = self.t_last_s + (k - self.k_last) * period
            self._advance_to(t_k)
            self._watchdog(k)
            self.k_last = k
            self.t_last_s = t_k
        self.sync_wall_s = now_s
        self.sync_count += 1
        return self._outputs(now_s)

    def _heartbeat_interval(self, message: str) -> int:
        return heartbeat_interval_steps(
            self.db, message, mode=self.mode, period_s=self.period_s, every=self.diag_every
        )

    def _start_run(self, k: int, period: float) -> None:
        self.state = "Running"
        self.reason = "None"
        self.stopped = False
        self.period_s = period
        self.safety.heartbeat_interval_steps = self._heartbeat_interval("Heartbeat_Controller")
        self.k_last = k
        self.t_last_s = k * period
        self.plant = with_time(self.plant, self.t_last_s)
        self.cmd_step = k - 1
        self.hold.answered = k - 1
        self.safety.start(k)  # the first periods of a run count from here
        self.schedule.start(self._safe_command(self.t_last_s), k, self.t_last_s, period)
        self._thrust_active = False

    def _on_thrust(self, sig: dict[str, Any], now_s: float) -> None:
        if not self.running or self.k_last is None:
            self.rx.stats.ignored += 1  # no run yet: nothing to answer
            return
        j = codec.nearest_step(int(sig["Step"]), self.k_last)
        mask = int(sig["GroupMask"])
        why = thrust_refusal(
            j, self.k_last, self.cmd_step, self.mode == "Realtime", mask, self.params
        )
        if why is not None:
            self._reject(why)
            return
        enabled = int(sig["ThrustEnable"]) == 1
        apply_t = self.schedule.command_time_s(j, self._clock(self.k_last, now_s))
        self.cmd_step = j
        cmd = Command(apply_t, float(sig["ThrustPressure"]) * 1e6, mask, enabled)
        self.schedule.add_command(cmd)
        why = self.safety.on_command(
            enabled, cmd.apply_t_s, self.safety.heartbeat_ok(self.k_last + 1)
        )
        if why is not None:
            self.reason = why

    def _on_load(self, sig: dict[str, Any], now_s: float) -> None:
        force = float(sig["LoadForce"]) * 1e3 if int(sig["LoadEnable"]) == 1 else 0.0
        if not self.running or self.k_last is None:
            self.schedule.add_prerun_load(int(sig["Step"]), force)
            return
        j = codec.nearest_step(int(sig["Step"]), self.k_last)
        if j < self.k_last:
            self._reject(f"LoadCmd({j}) for a step already done (last {self.k_last})")
            return
        apply_t = self.schedule.load_time_s(j, self._clock(self.k_last, now_s))
        self.schedule.add_load(apply_t, force)

    def _clock(self, k_last: int, now_s: float) -> RunClock:
        """Where the run is, for the schedule's apply times."""
        realtime = self.mode == "Realtime"
        return RunClock(k_last, self.t_last_s, self.period_s, realtime, now_s - self.sync_wall_s)

    def _reject(self, why: str) -> None:
        """Drop a decoded frame that must not reach the plant; counted as RejectedFrames."""
        self.rejected_extra += 1
        self.last_rejected = why
        LOG.info("rejected: %s", why)

    # ---- plant --------------------------------------------------------------------------------

    def _advance_to(self, t_end: float) -> None:
        self.plant, self._thrust_active, released = advance_to(
            self.params, self.plant, t_end, self.schedule, self.safety, self.fault_state
        )
        if released:
            self.state = "Running"
            self.reason = "None"

    def _watchdog(self, k: int) -> None:
        reason = self.safety.watchdog(k, self.cmd_step, self.plant.position_m)
        if reason is None:
            return
        self._thrust_active = False
        self.state = "SafeStop"
        self.reason = reason

    # ---- outputs ------------------------------------------------------------------------------

    def _outputs(self, now_s: float) -> list[can.Message]:
        k = self.k_last if self.k_last is not None else 0
        active = self._thrust_active and self.state == "Running"
        out, self._encoder_mm = self.frames.step(
            self.params, self.plant, self.fault_state, self.rng, self.state, k, active
        )
        if k % self.diag_every == 0:
            out += self.frames.truth(self.params, self.plant)
        if self.frames.heartbeat.due_at(
            k, mode=self.mode, period_s=self.period_s, every=self.diag_every,
            state=self.state, reason=self.reason,
        ):  # fmt: skip
            out.append(self._heartbeat(now_s))
        return out

    def _heartbeat(self, now_s: float) -> can.Message:
        return self.frames.heartbeat.message_for(
            self.tx,
            self.state,
            self.reason,
            self.rx.stats,
            now_s,
            rejected_extra=self.rejected_extra,
        )

    @property
    def dropped_frames(self) -> dict[str, int]:
        """Counts of dropped frames, as the heartbeat reports them."""
        st = self.rx.stats
        return {
            "crc_errors": st.crc_errors,
            "counter_errors": st.counter_errors,
            "rejected": st.rejected + self.rejected_extra,
        }
