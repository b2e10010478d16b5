"""The bench's judgement of a run: the per-step series, the metrics and the outcome, from what
the loop measured (never from what the controller says about itself)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from bench.record.recorder import Recorder
from bench.record.summary import frames_section, safety_section, stats
from bench.run import series as series_mod
from bench.run.loop import BenchLoop
from bench.run.metrics import Findings, compute_metrics, judge, stuck_encoder
from bench.scenario.load import Scenario
from bench.scenario.rigfile import RigBounds

#: the security section when the bus could not report (the run ended before it was read)
NO_REPORT: dict[str, Any] = {
    "foreign_frames": {},
    "foreign_sources": {},
    "shed_frames": 0,
    "alone_on_bus": None,
}


def judge_run(
    scenario: Scenario,
    loop: BenchLoop,
    recorder: Recorder,
    bounds: RigBounds,
    folder: Path,
    *,
    realtime: bool,
    last_step: int,
    problems: Sequence[tuple[str, str]],
    bus_report: dict[str, Any] | None,
) -> tuple[dict[str, Any], str, list[str], dict[str, Any]]:
    """``(metrics, outcome, reasons, summary sections)``; writes ``series.npz`` and the derived
    series of the recording."""
    s = scenario
    ev = loop.ev
    found = list(loop.problems) + list(problems)
    series = series_mod.build(
        s, ev.data, bounds, last_step, loop.clock.latency_ms, loop.clock.jitter_ms
    )
    for k in range(len(series["step"])):
        for name in ("reference_mm", "error_mm", "thrust_kN"):
            value = float(series[name][k])
            if math.isfinite(value):
                recorder.derived(name, k, value)
    for name, values in (
        ("command_latency_ms", loop.clock.latency_ms),
        ("sync_jitter_ms", loop.clock.jitter_ms),
    ):
        for k, v in values.items():
            recorder.derived(name, k, v)
    try:
        series_mod.write(folder, series)
    except OSError as err:
        found.append(("error", f"the bench cannot write the run: {err}"))
    metrics = compute_metrics(
        series["t_s"],
        series["error_mm"],
        position_mm=series["position_mm"],
        thrust_kN=series["thrust_kN"],
        saturation=series["saturation"],
        dut_reference_offset_mm=series["dut_desired_mm"] - series["reference_mm"],
        latency_ms=series["command_latency_ms"] if realtime else None,
        jitter_ms=series["sync_jitter_ms"] if realtime else None,
        settle_dwell_s=s.expect.settle_dwell_s,
    )
    security = bus_report or NO_REPORT
    for name, count in sorted(security["foreign_frames"].items()):
        sources = ", ".join(security["foreign_sources"].get(name, ["?"]))
        found.append(
            (
                "error",
                f"foreign frames on {name} from session {sources} "
                f"({count} dropped): the run is invalid",
            )
        )
    if security["shed_frames"]:
        found.append(
            (
                "error",
                f"the bench's receive queue overflowed: {security['shed_frames']} frames shed",
            )
        )
    for kind, count in sorted(recorder.writer.dropped.items()):
        found.append(
            (
                "error",
                f"the recorder's queue was full: {count} {kind} items not written "
                "(the recording is incomplete; its writer thread was starved)",
            )
        )
    if last_step >= 0 and ev.last_feedback_step < 0 and not found:
        found.append(("error", "no rig feedback arrived"))
    thrust = {k: float(v) for k, v in enumerate(series["thrust_kN"]) if math.isfinite(v)}
    sensor = stuck_encoder(
        ev.data.position_mm,
        ev.data.thrust_active,
        ev.data.end_stop,
        thrust,
        ev.data.load_kN,
        bounds.stiction_force_N * 1e-3,
    )
    findings = Findings(
        safe_stop=ev.safe_stop_step is not None,
        dut_fault=ev.dut_fault,
        sensor_fault=sensor,
        problems=tuple(found),
        realtime=realtime,
        period_s=s.period_s,
    )
    outcome, reasons = judge(metrics, s.expect, findings)
    sections = {
        "frames": frames_section(loop.sent, loop.received, recorder, loop.clock.missed_steps),
        "timing": timing_section(loop),
        "security": security,
        "safety": safety_section(ev.safe_stop_step, ev.safe_stop_reason, s.period_s),
        "dut": {
            "last_state": ev.peers.get("controller"),
            "last_reason": ev.peer_reason.get("controller"),
            "fault": ev.dut_fault,
        },
        "ended_early": loop.ended_early,
        "notes": list(loop.notes),
    }
    return metrics.as_dict(), outcome, reasons, sections


def timing_section(loop: BenchLoop) -> dict[str, Any]:
    """Command latency and sync jitter (p50 / p99 / max), every step that missed its deadline
    (:mod:`bench.run.wall_loop`), the stalls, the scheduling policy each party ran under and
    what the garbage collector did (realtime; in lockstep the wall clock decides nothing)."""
    pacer = getattr(loop, "gc_pacer", None)
    return {
        "command_latency_ms": stats(loop.clock.latency_ms.values()),
        "rig_response_ms": stats(loop.clock.rig_response_ms.values()),
        "controller_response_ms": stats(loop.clock.controller_response_ms.values()),
        "sync_jitter_ms": stats(loop.clock.jitter_ms.values()),
        "missed_deadlines": getattr(loop, "deadline_missed", 0),
        "missed_deadline_steps": list(getattr(loop, "deadline_misses", [])),
        "stalls": list(getattr(loop, "stalls", [])),
        "policy": getattr(loop, "policy", None),
        "gc": None if pacer is None else pacer.as_dict(),
    }
