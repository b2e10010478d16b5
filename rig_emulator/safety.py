"""The rig's interlock: the SafeStop latch, its release, and the step-counted watchdog.

No valid ``ThrustCmd`` for 3 periods, or no controller heartbeat for 3 heartbeat intervals (both
counted in BenchSync steps; the heartbeat interval is 1 step unless the run sends heartbeats every
N steps, docs/hil.md "Frame rates"), latches SafeStop: the thrust valve goes to the rig's safe
pressure and the cylinders are locked against retraction (pilot-operated check valves), so the rig
holds its position. Only ThrustEnable 0 then 1 (with the heartbeat present) releases it, from the
plant time the releasing command applies. ThrustEnable 0 alone (not latched) is the same hold
without SafeStop. No I/O here: :class:`rig_emulator.node.RigNode` asks and tells.
"""

from __future__ import annotations

import logging

from rig_emulator.schedule import EPS_S

LOG = logging.getLogger(__name__)

WATCHDOG_PERIODS = 3


class SafetyLatch:
    """SafeStop latch, re-enable sequence, retraction lock and the two watchdogs."""

    def __init__(self) -> None:
        self.latched = False
        self.release_t_s: float | None = None  # plant time the latch opens (a release is on)
        self.reenable_armed = False  # ThrustEnable 0 arrived while latched
        self.lock_m: float | None = None  # position the cylinders are locked at (None: free)
        self.hb_step = -1  # BenchSync step at which the controller's last heartbeat arrived
        self.heartbeat_interval_steps = 1  # steps between two controller heartbeats

    def start(self, k: int) -> None:
        """A run starts at step ``k``: unlatched, the heartbeat counted from here."""
        self.hb_step = k - 1
        self.latched = False
        self.release_t_s = None
        self.reenable_armed = False

    def heartbeat_ok(self, k: int) -> bool:
        """At BenchSync(k): a controller heartbeat arrived within the last 3 intervals."""
        return (k - 1) - self.hb_step < WATCHDOG_PERIODS * self.heartbeat_interval_steps

    def on_command(self, enabled: bool, apply_t_s: float, heartbeat_ok: bool) -> str | None:
        """A valid command while latched: arm (enable 0), release (then enable 1), or the reason
        to report ("ReEnableRequired"). None: nothing to report."""
        if not self.latched or self.release_t_s is not None:
            return None
        if not enabled:
            self.reenable_armed = True
        elif self.reenable_armed and heartbeat_ok:
            self.release_t_s = apply_t_s
        else:
            return "ReEnableRequired"
        return None

    def safe_at(self, t_s: float, command_enabled: bool) -> bool:
        """At plant time ``t_s`` the rig holds (latched and not yet released, or disabled)."""
        if self.latched and (self.release_t_s is None or t_s < self.release_t_s - EPS_S):
            return True
        return not command_enabled

    def release_after(self, t_s: float) -> float | None:
        """The release time, when one is pending after ``t_s``."""
        if self.latched and self.release_t_s is not None and self.release_t_s > t_s:
            return self.release_t_s
        return None

    def released_by(self, t_end_s: float) -> bool:
        """Open the latch if its release time is reached by ``t_end_s``; True if it opened."""
        if self.latched and self.release_t_s is not None and self.release_t_s <= t_end_s + EPS_S:
            self.latched = False
            self.release_t_s = None
            return True
        return False

    def watchdog(self, k: int, cmd_step: int, position_m: float) -> str | None:
        """At BenchSync(k): latch if a watchdog tripped; returns its reason (None: no trip)."""
        if self.latched:
            return None
        reason = None
        if (k - 1) - cmd_step >= WATCHDOG_PERIODS:
            reason = "CommandTimeout"
        elif not self.heartbeat_ok(k):
            reason = "ControllerHeartbeatLost"
        if reason is None:
            return None
        LOG.warning("rig safe-stop at step %d: %s", k, reason)
        self.latched = True
        self.release_t_s = None
        self.reenable_armed = False
        self.lock_m = position_m
        return reason
