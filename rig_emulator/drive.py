"""The plant driven through the rig's schedule and its latch, from one change to the next.

Between two BenchSync the plant advances in segments: a segment ends where a command or a load
starts to apply (:mod:`rig_emulator.schedule`), where the SafeStop latch opens
(:mod:`rig_emulator.safety`) or where an injected fault changes (:mod:`rig_emulator.plant_faults`).
While the rig holds (latched or disabled) the valve is at the safe pressure on every group and the
cylinders are locked against retraction at the position where the hold began. Pure: no I/O.
"""

from __future__ import annotations

from rig_emulator.params import RigParams
from rig_emulator.plant import PlantState, advance, with_time
from rig_emulator.plant_faults import FaultState
from rig_emulator.safety import SafetyLatch
from rig_emulator.schedule import EPS_S, Schedule


def advance_to(
    p: RigParams,
    plant: PlantState,
    t_end_s: float,
    schedule: Schedule,
    safety: SafetyLatch,
    fault_state: FaultState,
) -> tuple[PlantState, bool, bool]:
    """Advance ``plant`` to ``t_end_s``; returns ``(plant, thrust_active, released)`` (the thrust
    drives the cylinders at ``t_end_s``; the latch opened on the way)."""
    t = plant.t_s
    while t < t_end_s - EPS_S:
        schedule.apply_due(t)
        t_next = schedule.next_change_s(t_end_s)
        release = safety.release_after(t)
        if release is not None:
            t_next = min(t_next, release)
        t_next = fault_state.next_event_s(t, t_next)
        cmd = schedule.command
        if safety.safe_at(t, cmd.enabled):
            if safety.lock_m is None:
                safety.lock_m = plant.position_m
            pressure, mask, lock = p.thrust_pressure_safe_Pa, p.all_groups_mask, safety.lock_m
        else:
            safety.lock_m = None
            pressure, mask, lock = cmd.pressure_Pa, cmd.group_mask, None
        seg_params, pressure, load = fault_state.plant_inputs(
            p, plant, t, pressure, schedule.load_N
        )
        plant = advance(
            seg_params,
            plant,
            thrust_pressure_setpoint_Pa=pressure,
            load_force_N=load,
            group_mask=mask,
            dt_s=t_next - t,
            retract_lock_m=lock,
        )
        t = t_next
    if plant.t_s != t_end_s:  # the segments' sum is usually t_end_s exactly: no copy then
        plant = with_time(plant, t_end_s)
    released = safety.released_by(t_end_s)
    return plant, not safety.safe_at(t_end_s, schedule.command.enabled), released
