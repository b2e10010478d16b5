"""The rig's CAN node: frames in, plant stepped on BenchSync, sensor and truth frames out.

:class:`RigNode` holds all the logic and never touches a bus (``on_frame(msg, now_s)`` returns the
frames to send), so it is unit-tested by feeding it frames. :func:`run` is the thin loop that moves
frames between a ``can.BusABC`` and the node. Frames are encoded and decoded only through
:mod:`protocol.codec`; values are in DBC units on the wire and SI inside.

Timing (docs/hil.md "Lockstep"): on ``BenchSync(k)`` (Run) the plant advances to t_k = k*Period with
the commands received. In lockstep, ``SyncCommand`` Run says the bench has ``ThrustCmd(k-1)``:
if it has not reached the rig yet (frames of different senders are not ordered with respect to each
other on zenoh or behind a gateway), the rig holds the sync until that command arrives, or until a
later frame of the controller (its diagnostics or its ``Status_Controller``) proves it lost.
``RunNoCommand`` says no command answers step k-1: the rig advances at once. No wall-clock
threshold decides anything: while it waits for the next sync the rig repeats its
``Status_Rig`` (the last step it answered) with its idle heartbeat, which changes timing only.
``ThrustCmd(j)`` answers ``RigFeedback(j)`` and applies from t_j + latency in
lockstep (``--latency-s``, default 0), or from its arrival in realtime (arrival measured from the
arrival of the last BenchSync). ``LoadCmd(j)`` applies from t_j (or from its arrival if later).

Safety: no valid ThrustCmd for 3 periods, or no controller heartbeat for 3 periods (both counted in
BenchSync steps), latches SafeStop: the thrust valve goes to ``thrust_pressure_safe_Pa`` and the
cylinders are locked against retraction (pilot-operated check valves), so the rig holds its
position. Only ThrustEnable 0 then 1 (with the heartbeat present) releases it. ThrustEnable 0 alone
(not latched) is the same hold without SafeStop. Frames failing E2E, for an old or future step, or
out of range are dropped and counted in Heartbeat_Rig.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import can
import numpy as np

from protocol import codec
from rig_emulator import sensors
from rig_emulator.params import RigParams
from rig_emulator.plant import (
    PlantState,
    advance,
    friction_force_N,
    initial_state,
    load_force_N,
    thrust_force_N,
    with_time,
)
from rig_emulator.plant_faults import RigFaults

LOG = logging.getLogger(__name__)

WATCHDOG_PERIODS = 3
COMMAND_STALE_STEPS = 16  # a command older than this is implausible (the watchdog trips at 3)
_RECEIVES = (
    "BenchSync",
    "ThrustCmd",
    "LoadCmd",
    "Heartbeat_Controller",
    "ControllerDiag",
    "Status_Controller",
)
_EPS_S = 1e-12


@dataclass(frozen=True)
class _Command:
    apply_t_s: float
    pressure_Pa: float
    group_mask: int
    enabled: bool


class RigNode:
    """The emulated rig as a CAN node (no bus inside; see the module docstring).

    :param params: the rig.
    :param start_position_m: initial position (default: the rig's ``start_position_m``).
    :param latency_s: lockstep command latency (a command for step j applies from t_j + latency).
    :param seed: seed of the gauge noise and of the fault injection.
    :param faults: rig-side fault injection (default: none).
    :param heartbeat_period_s: wall-clock period of the heartbeat and status while no BenchSync
        arrives (timing only: a repeat never changes a control frame).
    """

    def __init__(
        self,
        params: RigParams,
        *,
        start_position_m: float | None = None,
        latency_s: float = 0.0,
        seed: int | None = None,
        faults: RigFaults | None = None,
        db: codec.ProtocolDatabase | None = None,
        heartbeat_period_s: float = 0.08,
    ) -> None:
        if not (latency_s >= 0.0 and math.isfinite(latency_s)):
            from protocol.errors import ConfigError

            raise ConfigError(f"latency_s: expected a finite value >= 0, got {latency_s!r}")
        self.params = params
        self.db = db or codec.load()
        self.tx = codec.Transmitter(self.db)
        self.rx = codec.Receiver(self.db, names=_RECEIVES)
        self.rx.plausible["ThrustCmd"] = self._command_step_plausible
        x0 = params.start_position_m if start_position_m is None else start_position_m
        self.plant: PlantState = initial_state(params, x0)
        self.latency_s = float(latency_s)
        self.rng = np.random.default_rng(seed)
        self.faults = faults or RigFaults()
        self.fault_state = self.faults.start(seed)
        self.heartbeat_period_s = heartbeat_period_s
        self.state = "Init"
        self.reason = "Startup"
        self.mode = "Lockstep"
        self.period_s = 0.08
        self.k_last: int | None = None
        self.t_last_s = 0.0
        self.sync_wall_s = 0.0
        self.cmd_step = -1  # step of the last valid ThrustCmd
        self.hb_step = -1  # BenchSync step at which the controller's last heartbeat arrived
        self.rejected_extra = 0  # old / future step, bad group mask (the codec counts the rest)
        self.stopped = False  # a BenchSync Stop has arrived
        self.sync_count = 0
        self.last_error = ""
        self.last_rejected = ""
        self._cmd = _Command(0.0, params.thrust_pressure_safe_Pa, params.all_groups_mask, False)
        self._pending_cmds: list[_Command] = []
        self._load_N = 0.0
        self._pending_loads: list[tuple[float, float]] = []  # (apply time, force N)
        self._prerun_loads: list[tuple[int, float]] = []  # (step, force N) before the first sync
        self._latched = False
        self._release_t_s: float | None = None
        self._reenable_armed = False
        self._lock_m: float | None = None
        self._thrust_active = False
        self._hb_alive = 0
        self._last_hb_wall_s = -math.inf
        self._held_sync: tuple[dict[str, Any], float] | None = None
        self._answered = -1  # last step the controller answered (a command, diagnostics, status)
        self._encoder_mm: float | None = None  # the last encoder reading sent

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
            name = decoded.name
            if name == "BenchSync":
                if self._should_hold(decoded.signals):
                    out = self._release_held(now_s) if self._held_sync is not None else []
                    self._held_sync = (decoded.signals, now_s)
                    return out
                return self._release_held(now_s) + self._on_sync(decoded.signals, now_s)
            if name == "ThrustCmd":
                if self.k_last is not None:  # received, even if rejected: step j is answered
                    j = codec.nearest_step(int(decoded.signals["Step"]), self.k_last)
                    self._answered = max(self._answered, min(j, self.k_last))
                self._on_thrust(decoded.signals, now_s)
                return self._release_if_answered(now_s)
            if name == "LoadCmd":
                self._on_load(decoded.signals, now_s)
            elif name in ("ControllerDiag", "Status_Controller"):
                # frames of one sender keep their order: the controller's diagnostics of step j
                # (sent right after ThrustCmd(j)) or its status "answered j" without ThrustCmd(j)
                # prove that command lost
                if self.k_last is not None:
                    sig = decoded.signals
                    if name == "ControllerDiag":
                        j = codec.nearest_step(int(sig["DiagStep"]), self.k_last, 16)
                    elif int(sig["Answered"]) == 1:
                        j = codec.nearest_step(int(sig["Step"]), self.k_last)
                    else:
                        j = -1
                    self._answered = max(self._answered, min(j, self.k_last))
                return self._release_if_answered(now_s)
            elif name == "Heartbeat_Controller":
                self.hb_step = self.k_last if self.k_last is not None else -1
            return []
        except Exception as err:  # a bug must not kill the node silently: report Fault
            LOG.exception("rig node internal error")
            self.state = "Fault"
            self.reason = "InternalError"
            self.last_error = f"{type(err).__name__}: {err}"
            return [self._heartbeat(now_s)]

    def _should_hold(self, sig: dict[str, Any]) -> bool:
        """Lockstep: hold BenchSync(k) Run while the ThrustCmd(k-1) the bench has is in flight."""
        if (
            sig["SyncCommand"] != "Run"
            or sig["RunMode"] != "Lockstep"
            or not self.running
            or self.k_last is None
        ):
            return False
        k = int(sig["Step"])
        return k > self.k_last and self._answered < k - 1

    def _release_if_answered(self, now_s: float) -> list[can.Message]:
        if self._held_sync is not None and self._answered >= int(self._held_sync[0]["Step"]) - 1:
            return self._release_held(now_s)
        return []

    def _release_held(self, now_s: float) -> list[can.Message]:
        if self._held_sync is None:
            return []
        sig, _ = self._held_sync
        self._held_sync = None
        return self._on_sync(sig, now_s)

    def on_idle(self, now_s: float) -> list[can.Message]:
        """Called when nothing arrived for a while: the heartbeat and the status (the last step
        answered) once per heartbeat period. Timing only: nothing here changes the plant."""
        if self.state == "Init":
            self.state = "Ready"
        if now_s - self._last_hb_wall_s >= self.heartbeat_period_s:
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
        answered = self.running and self.k_last is not None
        return self.tx.message(
            "Status_Rig",
            {
                "RigState": self.state,
                "Step": codec.step16(self.k_last or 0) if answered else 0,
                "EncoderPosition": self._clip("Status_Rig", "EncoderPosition", self._encoder_mm),
                "Answered": int(answered),
            },
        )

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
            self._start_run(k, period, now_s)
        else:
            assert self.k_last is not None
            if k <= self.k_last:
                self._reject(f"BenchSync({k}) for a step already done (last {self.k_last})")
                return []
            self.period_s = period
            t_k = self.t_last_s + (k - self.k_last) * period
            self._advance_to(t_k)
            self._watchdog(k, t_k)
            self.k_last = k
            self.t_last_s = t_k
        self.sync_wall_s = now_s
        self.sync_count += 1
        return self._outputs(now_s)

    def _start_run(self, k: int, period: float, now_s: float) -> None:
        self.state = "Running"
        self.reason = "None"
        self.stopped = False
        self.period_s = period
        self.k_last = k
        self.t_last_s = k * period
        self.plant = with_time(self.plant, self.t_last_s)
        self.cmd_step = k - 1
        self._answered = k - 1
        self.hb_step = k - 1  # the first periods of a run count from here
        self._latched = False
        self._release_t_s = None
        self._reenable_armed = False
        self._cmd = _Command(
            self.t_last_s, self.params.thrust_pressure_safe_Pa, self.params.all_groups_mask, False
        )
        self._pending_cmds.clear()
        self._pending_loads = [
            (max(self.t_last_s + (j - k) * period, self.t_last_s), f) for j, f in self._prerun_loads
        ]
        self._prerun_loads.clear()
        self._thrust_active = False

    def _on_thrust(self, sig: dict[str, Any], now_s: float) -> None:
        if not self.running or self.k_last is None:
            self.rx.stats.ignored += 1  # no run yet: nothing to answer
            return
        j = codec.nearest_step(int(sig["Step"]), self.k_last)
        lowest = self.k_last - 1 if self.mode == "Realtime" else self.k_last
        if not lowest <= j <= self.k_last or j <= self.cmd_step:
            self._reject(
                f"ThrustCmd({j}) outside the accepted steps [{lowest}, {self.k_last}] "
                f"or not after the last one ({self.cmd_step})"
            )
            return
        mask = int(sig["GroupMask"])
        if mask & ~self.params.all_groups_mask:
            self._reject(
                f"ThrustCmd({j}) GroupMask {mask} drives a group rig "
                f"{self.params.name!r} does not have "
                f"(valid bits {self.params.all_groups_mask})"
            )
            return
        enabled = int(sig["ThrustEnable"]) == 1
        if self.mode == "Realtime":
            apply_t = self.t_last_s + max(0.0, now_s - self.sync_wall_s)
        else:
            apply_t = self.t_last_s + (j - self.k_last) * self.period_s + self.latency_s
        self.cmd_step = j
        self._answered = max(self._answered, j)
        cmd = _Command(
            max(apply_t, self.t_last_s), float(sig["ThrustPressure"]) * 1e6, mask, enabled
        )
        self._pending_cmds.append(cmd)
        self._pending_cmds.sort(key=lambda c: c.apply_t_s)
        if self._latched and self._release_t_s is None:
            if not enabled:
                self._reenable_armed = True
            elif self._reenable_armed and self._heartbeat_ok(self.k_last + 1):
                self._release_t_s = cmd.apply_t_s
            else:
                self.reason = "ReEnableRequired"

    def _on_load(self, sig: dict[str, Any], now_s: float) -> None:
        force = float(sig["LoadForce"]) * 1e3 if int(sig["LoadEnable"]) == 1 else 0.0
        if not self.running or self.k_last is None:
            self._prerun_loads.append((int(sig["Step"]), force))
            return
        j = codec.nearest_step(int(sig["Step"]), self.k_last)
        if j < self.k_last:
            self._reject(f"LoadCmd({j}) for a step already done (last {self.k_last})")
            return
        apply_t = self.t_last_s + (j - self.k_last) * self.period_s
        if self.mode == "Realtime":
            apply_t = max(apply_t, self.t_last_s + max(0.0, now_s - self.sync_wall_s))
        self._pending_loads.append((apply_t, force))
        self._pending_loads.sort(key=lambda p: p[0])

    def _reject(self, why: str) -> None:
        """Drop a decoded frame that must not reach the plant; counted as RejectedFrames."""
        self.rejected_extra += 1
        self.last_rejected = why
        LOG.info("rejected: %s", why)

    # ---- plant --------------------------------------------------------------------------------

    def _safe_at(self, t_s: float) -> bool:
        if self._latched and (self._release_t_s is None or t_s < self._release_t_s - _EPS_S):
            return True
        return not self._cmd.enabled

    def _advance_to(self, t_end: float) -> None:
        p = self.params
        t = self.plant.t_s
        while t < t_end - _EPS_S:
            while self._pending_cmds and self._pending_cmds[0].apply_t_s <= t + _EPS_S:
                self._cmd = self._pending_cmds.pop(0)
            while self._pending_loads and self._pending_loads[0][0] <= t + _EPS_S:
                self._load_N = self._pending_loads.pop(0)[1]
            t_next = t_end
            if self._pending_cmds:
                t_next = min(t_next, self._pending_cmds[0].apply_t_s)
            if self._pending_loads:
                t_next = min(t_next, self._pending_loads[0][0])
            if self._latched and self._release_t_s is not None and self._release_t_s > t:
                t_next = min(t_next, self._release_t_s)
            t_next = self.fault_state.next_event_s(t, t_next)
            safe = self._safe_at(t)
            if safe:
                if self._lock_m is None:
                    self._lock_m = self.plant.position_m
                pressure, mask, lock = p.thrust_pressure_safe_Pa, p.all_groups_mask, self._lock_m
            else:
                self._lock_m = None
                pressure, mask, lock = self._cmd.pressure_Pa, self._cmd.group_mask, None
            self._thrust_active = not safe
            seg_params, pressure, load = self.fault_state.plant_inputs(
                p, self.plant, t, pressure, self._load_N
            )
            self.plant = advance(
                seg_params,
                self.plant,
                thrust_pressure_setpoint_Pa=pressure,
                load_force_N=load,
                group_mask=mask,
                dt_s=t_next - t,
                retract_lock_m=lock,
            )
            t = t_next
        self.plant = with_time(self.plant, t_end)
        if self._latched and self._release_t_s is not None and self._release_t_s <= t_end + _EPS_S:
            self._latched = False
            self._release_t_s = None
            self.state = "Running"
            self.reason = "None"
        self._thrust_active = not self._safe_at(t_end)

    def _heartbeat_ok(self, k: int) -> bool:
        return (k - 1) - self.hb_step < WATCHDOG_PERIODS

    def _watchdog(self, k: int, t_k: float) -> None:
        if self._latched:
            return
        reason = None
        if (k - 1) - self.cmd_step >= WATCHDOG_PERIODS:
            reason = "CommandTimeout"
        elif not self._heartbeat_ok(k):
            reason = "ControllerHeartbeatLost"
        if reason is None:
            return
        LOG.warning("rig safe-stop at step %d: %s", k, reason)
        self._latched = True
        self._release_t_s = None
        self._reenable_armed = False
        self._lock_m = self.plant.position_m
        self._thrust_active = False
        self.state = "SafeStop"
        self.reason = reason

    # ---- outputs ------------------------------------------------------------------------------

    def _clip(self, message: str, signal: str, value: float) -> float:
        sig = self.db.message(message).get_signal_by_name(signal)
        lo = sig.minimum if sig.minimum is not None else -math.inf
        hi = sig.maximum if sig.maximum is not None else math.inf
        return min(max(value, lo), hi)

    def _outputs(self, now_s: float) -> list[can.Message]:
        p = self.params
        st = self.plant
        k = self.k_last if self.k_last is not None else 0
        seen_x, thrust_bias, load_bias = self.fault_state.sensor_view(p, st)
        r = sensors.sample(
            p,
            st,
            rng=self.rng,
            position_m=seen_x,
            thrust_bias_Pa=thrust_bias,
            load_bias_Pa=load_bias,
        )
        step = codec.step16(k)
        self._encoder_mm = self._clip(
            "RigFeedback", "EncoderPosition", r.encoder_position_m(p) * 1e3
        )
        out = [
            self.tx.message(
                "RigFeedback",
                {
                    "RigState": self.state,
                    "Step": step,
                    "EncoderPosition": self._encoder_mm,
                    "EndStopRetracted": int(r.end_stop_retracted),
                    "EndStopExtended": int(r.end_stop_extended),
                    "ThrustActive": int(self._thrust_active and self.state == "Running"),
                },
            ),
            self.tx.message(
                "RigPressures",
                {
                    "Step": step,
                    "ThrustPressure": r.thrust_pressure_Pa * 1e-6,
                    "LoadPressure": r.load_pressure_Pa * 1e-6,
                },
            ),
            self._truth(
                0, {"TruePosition": st.position_m * 1e3, "TrueVelocity": st.velocity_m_per_s * 1e3}
            ),
            self._truth(
                1,
                {
                    "FrictionForce": friction_force_N(p, st) * 1e-3,
                    "BristleDeflection": st.bristle_m * 1e6,
                },
            ),
            self._truth(
                2,
                {
                    "LoadForce": load_force_N(p, st) * 1e-3,
                    "ThrustForce": thrust_force_N(p, st) * 1e-3,
                },
            ),
            self._heartbeat(now_s),
        ]
        return out

    def _truth(self, mux: int, values: dict[str, float]) -> can.Message:
        names = ("Motion", "Friction", "Forces")
        signals: dict[str, Any] = {"TruthMux": names[mux]}
        for key, value in values.items():
            signals[key] = self._clip("RigTruth", key, value)
        return self.tx.message("RigTruth", signals)

    def _heartbeat(self, now_s: float) -> can.Message:
        st = self.rx.stats
        msg = self.tx.message(
            "Heartbeat_Rig",
            {
                "NodeState": self.state if self.state != "Init" else "Init",
                "AliveCounter": self._hb_alive,
                "Reason": self.reason,
                "CrcErrors": min(st.crc_errors, 65535),
                "CounterErrors": min(st.counter_errors, 65535),
                "RejectedFrames": min(st.rejected + self.rejected_extra, 65535),
            },
        )
        self._hb_alive = (self._hb_alive + 1) % 16
        self._last_hb_wall_s = now_s
        return msg

    @property
    def dropped_frames(self) -> dict[str, int]:
        """Counts of dropped frames, as the heartbeat reports them."""
        st = self.rx.stats
        return {
            "crc_errors": st.crc_errors,
            "counter_errors": st.counter_errors,
            "rejected": st.rejected + self.rejected_extra,
        }


def run(
    bus: can.BusABC,
    node: RigNode,
    stop_event: threading.Event,
    *,
    exit_on_stop: bool = False,
    poll_s: float = 0.02,
) -> str:
    """Move frames between ``bus`` and ``node`` until ``stop_event`` is set (or a BenchSync Stop
    arrives with ``exit_on_stop``). Returns why it ended. Never sleeps on the wall clock: it
    blocks in ``bus.recv`` for at most ``poll_s``.
    """
    node.state = "Ready" if node.state == "Init" else node.state
    for m in node.on_idle(time.monotonic()):
        bus.send(m)
    while not stop_event.is_set():
        msg = bus.recv(timeout=poll_s)
        now = time.monotonic()
        out = node.on_frame(msg, now) if msg is not None else node.on_idle(now)
        for m in out:
            bus.send(m)
        if msg is not None:
            for m in node.on_idle(now):
                bus.send(m)
        if exit_on_stop and node.stopped:
            return "BenchSync Stop received (--exit-on-stop)"
    return "stop requested"
