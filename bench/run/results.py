"""What a run hands back: its :class:`RunResult`, and the ``summary.json`` it writes at the end."""

from __future__ import annotations

import contextlib
import logging
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from bench.record import folder as folder_mod
from bench.record.summary import with_outcome
from bench.run.judgement import judge_run
from bench.run.metrics import EXIT_CODES, Findings, compute_metrics, judge

if TYPE_CHECKING:
    from bench.record.recorder import Recorder
    from bench.run.loop import BenchLoop
    from bench.run.nodes import Node
    from bench.run.options import RunOptions
    from bench.scenario.model import Scenario
    from bench.scenario.rigfile import RigBounds


class BenchRun(Protocol):
    """What the summary reads of a run: :class:`bench.run.runner.BenchRun` as it ends."""

    @property
    def scenario(self) -> Scenario: ...
    @property
    def options(self) -> RunOptions: ...
    @property
    def provenance(self) -> dict[str, Any]: ...
    @property
    def bus_spec(self) -> str: ...
    @property
    def node_runner(self) -> str: ...
    @property
    def folder(self) -> Path: ...
    @property
    def nodes(self) -> list[Node]: ...
    @property
    def problems(self) -> list[tuple[str, str]]: ...
    @property
    def interrupted(self) -> bool: ...
    @property
    def recorder(self) -> Recorder | None: ...
    @property
    def loop(self) -> BenchLoop | None: ...
    @property
    def bounds(self) -> RigBounds: ...
    @property
    def exit_codes(self) -> dict[str, int | None]: ...
    @property
    def last_step(self) -> int: ...
    @property
    def loop_wall_s(self) -> float | None: ...
    @property
    def loop_cpu_s(self) -> float | None: ...
    @property
    def bus_report(self) -> dict[str, Any] | None: ...


LOG = logging.getLogger("bench.run.runner")


@dataclass
class RunResult:
    folder: Path
    summary: dict[str, Any]

    @property
    def outcome(self) -> str:
        return str(self.summary["outcome"])

    @property
    def verdict(self) -> str:
        return self.outcome

    @property
    def exit_code(self) -> int:
        return EXIT_CODES.get(self.outcome, 3)


def summary_base(run: BenchRun) -> dict[str, Any]:
    s, o = run.scenario, run.options
    return {
        **run.provenance,
        "scenario": s.name,
        "description": s.description,
        "controller": o.controller,
        "rig": s.rig,
        "rig_source": o.rig,
        "bus": run.bus_spec,
        "mode": o.mode,
        "node_runner": run.node_runner,
        "seed": o.seed,
        "period_s": s.period_s,
        "duration_s": s.duration_s,
        "folder": str(run.folder),
        "metrics": {},
    }


def _judge(run: BenchRun) -> tuple[dict[str, Any], str, list[str], dict[str, Any]]:
    if run.loop is None or run.recorder is None:
        problems = list(run.problems) or [("error", "the run never started")]
        outcome, reasons = judge(
            compute_metrics(np.zeros(0), np.zeros(0)),
            run.scenario.expect,
            Findings(problems=tuple(problems)),
        )
        return {}, outcome, reasons, {}
    return judge_run(
        run.scenario,
        run.loop,
        run.recorder,
        run.bounds,
        run.folder,
        realtime=run.options.mode == "realtime",
        last_step=run.last_step,
        problems=run.problems,
        bus_report=run.bus_report,
    )


def _processes(run: BenchRun) -> dict[str, Any]:
    loop = run.loop
    return {
        n.name: {
            "pid": n.pid,
            "exit_code": run.exit_codes.get(n.name),
            "died_at_step": next((d.step for d in loop.deaths if d.node == n.name), None)
            if loop is not None
            else None,
        }
        for n in run.nodes
    }


def final_summary(run: BenchRun, wall_s: float) -> dict[str, Any]:
    """Judge the run and close its recording; the summary to write (never raises for judging)."""
    s = run.scenario
    try:
        metrics, outcome, reasons, sections = _judge(run)
    except Exception as err:  # judging must never lose the outcome
        LOG.error("judging the run failed\n%s", traceback.format_exc())
        metrics, outcome, sections = {}, "error", {}
        reasons = [text for _, text in run.problems] + [
            f"bench internal error while judging: {type(err).__name__}: {err}"
        ]
    steps_run = run.last_step + 1
    sim_s = max(0, run.last_step) * s.period_s
    loop_wall = run.loop_wall_s or wall_s
    summary = summary_base(run)
    summary.update(
        {
            "steps": steps_run,
            "wall_s": round(wall_s, 4),
            "loop_wall_s": round(loop_wall, 4),
            # CPU of the bench's process in the step loop (in-process runs: the nodes' too)
            "loop_cpu_s": None if run.loop_cpu_s is None else round(run.loop_cpu_s, 4),
            "realtime_factor": round(sim_s / loop_wall, 2) if loop_wall > 0 else None,
            "metrics": metrics,
            **sections,
            "processes": _processes(run),
            "interrupted": run.interrupted,
        }
    )
    summary = with_outcome(summary, outcome, list(dict.fromkeys(reasons)))  # each reason once
    if run.recorder is not None:
        if run.recorder.rerun is not None:  # the viewer's verdict panel
            with contextlib.suppress(Exception):
                run.recorder.rerun.log_summary(summary)
        with contextlib.suppress(Exception):
            run.recorder.close()
        folder_mod.trim_partial_line(run.folder / "can.log")
    summary["files"] = sorted(
        p.name for p in run.folder.iterdir() if p.suffix != ".tmp" and p.name != folder_mod.LOCK
    )
    LOG.info("files written in %s: %s", run.folder, ", ".join(summary["files"]))
    return summary
