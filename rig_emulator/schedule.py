"""The rig's schedule of inputs: the thrust commands and soil loads received, each with the plant
time it applies from (docs/hil.md "Lockstep").

``ThrustCmd(j)`` applies from t_j + latency in lockstep, or from its arrival in realtime (arrival
measured from the arrival of the last BenchSync). ``LoadCmd(j)`` applies from t_j (or from its
arrival if later); a load received before the first BenchSync waits for the run to start. No I/O
here: :class:`rig_emulator.node.RigNode` feeds it and steps the plant from one change to the next.
"""

from __future__ import annotations

from dataclasses import dataclass

from rig_emulator.params import RigParams

EPS_S = 1e-12  # two plant times closer than this are the same instant


@dataclass(frozen=True)
class Command:
    """One thrust command as the plant sees it."""

    apply_t_s: float
    pressure_Pa: float
    group_mask: int
    enabled: bool


@dataclass(frozen=True)
class RunClock:
    """Where the run is when a frame arrives: the last step run, its plant time, the period, the
    mode and the wall time since the last BenchSync arrived (realtime)."""

    k_last: int
    t_last_s: float
    period_s: float
    realtime: bool
    since_sync_s: float


class Schedule:
    """Pending commands and loads, ordered by their apply times, and the ones in force.

    :param safe: the command in force before any arrives (disabled, safe pressure, all groups).
    :param latency_s: lockstep command latency (a command for step j applies from t_j + latency).
    """

    def __init__(self, safe: Command, latency_s: float = 0.0) -> None:
        self.latency_s = float(latency_s)
        self.command = safe  # the command in force
        self.load_N = 0.0  # the soil load in force
        self.commands: list[Command] = []
        self.loads: list[tuple[float, float]] = []  # (apply time s, force N)
        self.prerun_loads: list[tuple[int, float]] = []  # (step, force N) before the first sync

    def start(self, safe: Command, k: int, t_s: float, period_s: float) -> None:
        """A run starts at step ``k`` (plant time ``t_s``): drop old commands, schedule the loads
        received before it."""
        self.command = safe
        self.commands.clear()
        self.loads = [(max(t_s + (j - k) * period_s, t_s), f) for j, f in self.prerun_loads]
        self.prerun_loads.clear()

    # ---- apply times --------------------------------------------------------------------------

    def command_time_s(self, j: int, clock: RunClock) -> float:
        """Plant time ``ThrustCmd(j)`` applies from (never before the last step's time)."""
        if clock.realtime:
            apply_t = clock.t_last_s + max(0.0, clock.since_sync_s)
        else:
            apply_t = clock.t_last_s + (j - clock.k_last) * clock.period_s + self.latency_s
        return max(apply_t, clock.t_last_s)

    @staticmethod
    def load_time_s(j: int, clock: RunClock) -> float:
        """Plant time ``LoadCmd(j)`` applies from: t_j, or its arrival in realtime if later."""
        apply_t = clock.t_last_s + (j - clock.k_last) * clock.period_s
        if clock.realtime:
            apply_t = max(apply_t, clock.t_last_s + max(0.0, clock.since_sync_s))
        return apply_t

    # ---- queue --------------------------------------------------------------------------------

    def add_command(self, cmd: Command) -> None:
        self.commands.append(cmd)
        self.commands.sort(key=lambda c: c.apply_t_s)

    def add_load(self, apply_t_s: float, force_N: float) -> None:
        self.loads.append((apply_t_s, force_N))
        self.loads.sort(key=lambda p: p[0])

    def add_prerun_load(self, step: int, force_N: float) -> None:
        self.prerun_loads.append((step, force_N))

    def apply_due(self, t_s: float) -> None:
        """Put in force every command and load due at plant time ``t_s``."""
        while self.commands and self.commands[0].apply_t_s <= t_s + EPS_S:
            self.command = self.commands.pop(0)
        while self.loads and self.loads[0][0] <= t_s + EPS_S:
            self.load_N = self.loads.pop(0)[1]

    def next_change_s(self, t_end_s: float) -> float:
        """The next apply time before ``t_end_s`` (or ``t_end_s``)."""
        t_next = t_end_s
        if self.commands:
            t_next = min(t_next, self.commands[0].apply_t_s)
        if self.loads:
            t_next = min(t_next, self.loads[0][0])
        return t_next


def thrust_refusal(
    j: int, k_last: int, cmd_step: int, realtime: bool, mask: int, p: RigParams
) -> str | None:
    """Why ``ThrustCmd(j)`` must not reach the plant (None: it may): a step outside the accepted
    ones (the last, or the one before in realtime), not after the last command, or a group the rig
    does not have."""
    lowest = k_last - 1 if realtime else k_last
    if not lowest <= j <= k_last or j <= cmd_step:
        return (
            f"ThrustCmd({j}) outside the accepted steps [{lowest}, {k_last}] "
            f"or not after the last one ({cmd_step})"
        )
    if mask & ~p.all_groups_mask:
        return (
            f"ThrustCmd({j}) GroupMask {mask} drives a group rig {p.name!r} does not have "
            f"(valid bits {p.all_groups_mask})"
        )
    return None
