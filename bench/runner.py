"""One bench run: start the rig and the controller, drive the clock and the scenario, record, judge.

The jobs live in their own modules: :mod:`bench.loop` (the clock, lockstep by evidence, realtime),
:mod:`bench.evidence` (what the frames prove), :mod:`bench.series` and :mod:`bench.metrics` (the
bench's own judgement), :mod:`bench.summary`, :mod:`bench.folder` (run folder, channel) and
:mod:`bench.nodes` (the node processes). This module ties them together so that every exit path —
a bad input, a dead or silent node, Ctrl-C, SIGTERM, a full disk, a bug — ends with an outcome in
``summary.json``, every file readable and no node left running.
"""

from __future__ import annotations

import contextlib
import importlib
import json
import logging
import math
import os
import shutil
import signal
import sys
import threading
import time
import traceback
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import numpy as np

from bench import folder as folder_mod
from bench import node_inputs
from bench import nodes as nodes_mod
from bench.fault_tables import check_faults
from bench.judgement import judge_run
from bench.loop import BenchLoop, RunAbortError
from bench.metrics import (
    EXIT_CODES,
    SETTLE_BAND_MM,
    SITE_TOLERANCE_MM,
    Findings,
    compute_metrics,
    judge,
)
from bench.provenance import provenance
from bench.recorder import Recorder
from bench.rigfile import load_bounds
from bench.scenario import Scenario, faults_to_toml
from bench.summary import with_outcome
from protocol import bus as bus_mod
from protocol import codec
from protocol.bus_faults import parse_bus_faults
from protocol.errors import ConfigError
from protocol.node import check_every

LOG = logging.getLogger(__name__)

CONTROLLERS = ("lugre", "lugre-tuned", "lugre-limited", "baseline", "baseline-limited", "pid")
MODES = ("lockstep", "realtime")
RIGS = ("emulated", "external")
START_TOLERANCE_MM = 0.5  # --rig external: how far from the scenario's start the rig may be


@dataclass(frozen=True)
class RunOptions:
    """How to run a scenario (the ``bench run`` options)."""

    controller: str = "lugre"
    rig: str = "emulated"
    bus: str = "virtual"
    mode: str = "lockstep"
    out: Path | None = None
    seed: int = 0
    arm: bool = False
    record_rrd: bool = True
    peer_timeout_s: float = 10.0
    startup_timeout_s: float = 60.0
    command_latency_s: float = 0.0
    diag_every: int = 1  # RigTruth/ControllerDiag when k % N == 0; lockstep heartbeats every N
    progress: bool = False
    overwrite: bool = False

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ConfigError(f"--mode {self.mode!r} is not one of {list(MODES)}")
        if self.rig not in RIGS:
            raise ConfigError(f"--rig {self.rig!r} is not one of {list(RIGS)}")
        if self.controller not in (*CONTROLLERS, "external") and ":" not in self.controller:
            raise ConfigError(
                f"--controller {self.controller!r} is not one of "
                f"{[*CONTROLLERS, 'external']} or module:Class"
            )
        for name in ("peer_timeout_s", "startup_timeout_s"):
            value = getattr(self, name)
            if (
                isinstance(value, bool)
                or not isinstance(value, int | float)
                or not math.isfinite(value)
                or not 0 < value <= 3600
            ):
                raise ConfigError(
                    f"--{name.replace('_', '-')} {value!r}: expected seconds in (0, 3600]"
                )
        if not (math.isfinite(self.command_latency_s) and 0 <= self.command_latency_s <= 10):
            raise ConfigError(
                f"--latency-s {self.command_latency_s!r}: expected seconds in [0, 10]"
            )
        check_every("--diag-every", self.diag_every)
        if bus_mod.is_real_interface(self.bus) and not self.arm:  # also rejects a bad spec
            raise ConfigError(
                f"--bus {self.bus} is a real CAN interface: nothing is sent to it without --arm "
                "(pass --arm once the rig is ready; in pytest, --hil-arm)"
            )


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


class Terminated(BaseException):
    """SIGTERM arrived (a BaseException, so that no ``except Exception`` swallows it)."""


@contextlib.contextmanager
def _sigterm_raises() -> Iterator[None]:
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    fired: list[int] = []

    def handler(signum: int, _frame: object) -> None:
        if not fired:  # once: the clean-up after it must not be interrupted again
            fired.append(signum)
            raise Terminated()

    old = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


class BenchRun:
    """Runs ``scenario`` with ``options``; :meth:`execute` returns the :class:`RunResult`."""

    def __init__(self, scenario: Scenario, options: RunOptions) -> None:
        self.scenario = scenario
        self.options = options
        self.provenance = provenance()  # started_at, command, version, commit, DBC sha256
        self.run_id = folder_mod.new_run_id()
        self.bus_spec = folder_mod.resolve_bus(options.bus, self.run_id)
        if scenario.faults:
            check_faults(scenario.faults, scenario.source or "faults")
        self.folder = folder_mod.run_folder(
            scenario.name, options.controller, options.out, overwrite=options.overwrite
        )
        self.summary_file = folder_mod.SummaryFile(self.folder)
        self.db = codec.load()
        self.nodes: list[nodes_mod.Node] = []
        self.problems: list[tuple[str, str]] = []
        self.interrupted = False
        self.bus: can.BusABC | None = None
        self.recorder: Recorder | None = None
        self.loop: BenchLoop | None = None
        self.exit_codes: dict[str, int | None] = {}
        self._bus_faults_path: Path | None = None
        self._last_step = -1
        self._loop_wall_s: float | None = None
        self.mesh: Any = None  # the run's private zenoh mesh (protocol.bus.make_run_mesh)
        self.bus_report: dict[str, Any] | None = None

    # -- set-up -------------------------------------------------------------------------------

    def _write_inputs(self) -> Path:
        """scenario.toml and faults.toml of the run; returns the rig file the emulator gets."""
        s = self.scenario
        (self.folder / "scenario.toml").write_text(s.to_toml())
        faults = s.faults
        if faults:
            path = self.folder / "faults.toml"
            path.write_text("\n".join(faults_to_toml(faults, "faults")) + "\n")
            if faults.get("bus"):
                bus_faults = parse_bus_faults(faults["bus"], default_seed=self.options.seed)
                if self._in_process and any(n.crash_after_frames >= 0 for n in bus_faults.nodes):
                    raise ConfigError(
                        "faults.bus.node.crash_after_frames kills a process: it "
                        "needs a bus between processes (--bus zenoh), not virtual"
                    )
                self._bus_faults_path = path
        if self.options.controller != "external":  # the DUT's own datasheet, as it got it
            datasheet = Path(node_inputs.controller_datasheet(s))
            shutil.copyfile(datasheet, self.folder / "controller.toml")
        return node_inputs.write_rig_file(s, self.folder)  # perturbed as the scenario says

    @property
    def _in_process(self) -> bool:
        return bus_mod.parse_bus_spec(self.bus_spec).interface == "virtual"

    def _node_bus(self, role: str) -> str:
        """The bus spec for ``role``: the run's bus, plus the fault table when there is one."""
        if self._bus_faults_path is None:
            return self.bus_spec
        p = bus_mod.parse_bus_spec(self.bus_spec)
        extra = (
            ("faults", str(self._bus_faults_path)),
            ("fault_role", role),
            ("fault_seed", str(self.options.seed)),
        )
        return str(bus_mod.BusSpec(p.interface, p.channel, p.options + extra))

    def _make_nodes(self, rig_file: Path) -> list[nodes_mod.Node]:
        o = self.options
        plans = []
        if o.rig == "emulated":
            rig_faults = self.scenario.faults.get("rig")
            faults_file = None
            if rig_faults:
                faults_file = self.folder / "rig_faults.toml"
                faults_file.write_text("\n".join(faults_to_toml(rig_faults, "faults")) + "\n")
            plans.append(
                (
                    "rig",
                    "rig_emulator",
                    nodes_mod.rig_args(
                        self.scenario,
                        str(rig_file),
                        self._node_bus("rig"),
                        seed=o.seed,
                        latency_s=o.command_latency_s,
                        diag_every=o.diag_every,
                        faults_file=faults_file,
                    ),
                )
            )
        if o.controller != "external":
            plans.append(
                (
                    "controller",
                    "controller",
                    nodes_mod.controller_args(
                        o.controller,
                        node_inputs.controller_datasheet(self.scenario),
                        self._node_bus("controller"),
                        diag_every=o.diag_every,
                    ),
                )
            )
        for _, module, args in plans:  # a bad input is a ConfigError before any node starts
            main = importlib.import_module(f"{module}.cli").main
            node_inputs.check_node(main, args, module)
        return nodes_mod.make_nodes(plans, in_process=self._in_process, folder=self.folder)

    def _preflight(self) -> str | None:
        """``--rig external``: what is missing before step 0 (None: ready)."""
        assert self.loop is not None
        ev = self.loop.ev
        if self.options.rig != "external":
            return None
        if ev.peers.get("rig") != "Ready":
            return f"rig in state Ready (it reports {ev.peers.get('rig')})"
        status = ev.rig_status
        if status is None:
            return "Status_Rig from the rig (its position is unknown)"
        at = float(status["EncoderPosition"])
        start = self.scenario.start_position_mm
        if abs(at - start) > START_TOLERANCE_MM:
            return (
                f"rig at the start position: it is at {at:.3f} mm, the scenario starts at "
                f"{start:.3f} mm (tolerance {START_TOLERANCE_MM} mm); move it there first "
                f"(an emulated rig: bench rig --start-position-mm {start})"
            )
        return None

    # -- the run ------------------------------------------------------------------------------

    def execute(self) -> RunResult:
        o = self.options
        started = time.perf_counter()
        # the inputs first: a bad one is one ConfigError line (exit 2) before any node starts
        rig_file = self._write_inputs()
        self.bounds = load_bounds(rig_file)
        self.nodes = self._make_nodes(rig_file)
        self.summary_file.reserve(with_outcome(self._summary_base(), "running", []))
        with _sigterm_raises():
            try:
                self._run()
            except RunAbortError as err:
                self.problems.append((err.outcome, err.reason))
            except ConfigError as err:
                self.problems.append(("config-error", str(err)))
            except KeyboardInterrupt:
                self.interrupted = True
                self.problems.append(
                    ("error", f"interrupted by the user (SIGINT) at step {self._step_now()}")
                )
            except Terminated:
                self.interrupted = True
                self.problems.append(("error", f"terminated (SIGTERM) at step {self._step_now()}"))
            except OSError as err:
                self.problems.append(("error", f"the bench cannot write the run: {err}"))
            except Exception as err:  # a bug of the bench: the run is invalid, and says why
                LOG.error("bench internal error\n%s", traceback.format_exc())
                self.problems.append(
                    ("error", f"bench internal error: {type(err).__name__}: {err}")
                )
            finally:
                self._finish()
            summary = self._summary(time.perf_counter() - started)
            with contextlib.suppress(OSError):
                self.summary_file.write(summary)
        if o.progress:
            print(file=sys.stderr)
        return RunResult(self.folder, summary)

    def _step_now(self) -> int:
        return self.loop.ev.step if self.loop is not None else 0

    def _run(self) -> None:
        s, o = self.scenario, self.options
        try:  # a zenoh run gets its own authenticated mesh; the bench's bus is its hub
            self.mesh = bus_mod.make_run_mesh(
                self.bus_spec,
                roster=("bench", "rig", "controller"),
                started=[n.name for n in self.nodes],
            )
        except ConfigError as err:  # the channel is taken: the run already there goes on
            raise RunAbortError("error", f"another run is on the bus: {err}") from err
        self.bus = bus_mod.open_bus(
            self._node_bus("bench"), arm=o.arm, role="bench", receive_own_messages=True
        )
        self.recorder = Recorder(
            self.folder,
            run_name=f"{s.name} / {o.controller}",
            recording_id=uuid.uuid4().hex,
            period_s=s.period_s,
            rrd=o.record_rrd,
            db=self.db,
            simulated_time=o.mode == "lockstep",
        )
        if self.recorder.rerun is not None:  # the zoomed error view's bands, before any step
            self.recorder.rerun.log_tolerance_bands(
                {
                    "settle": SETTLE_BAND_MM,
                    "site": SITE_TOLERANCE_MM,
                    "final": s.expect.final_error_mm_max,
                },
                s.steps,
                s.period_s,
            )
        if s.faults:
            self.recorder.event(
                0,
                f"faults injected in this run (seed {o.seed}): "
                f"{json.dumps(s.faults, sort_keys=True)}",
                "WARN",
            )
        self.loop = BenchLoop(
            s,
            self.bus,
            self.recorder,
            mode=o.mode,
            nodes=[],
            peer_timeout_s=o.peer_timeout_s,
            on_step=self._progress,
            channel=bus_mod.parse_bus_spec(self.bus_spec).channel,
        )
        self.loop.ev.diag_every = self.loop.heartbeat_every = o.diag_every
        self.loop.listen_for_other_bench()  # before anything is sent or started
        self.loop.nodes = self.nodes
        for node in self.nodes:
            fd = None
            if self.mesh is not None and isinstance(node, nodes_mod.ProcessNode):
                node.env, fd = self.mesh.child_secret(node.name)
                node.pass_fds = (fd,)
            node.start()
            if fd is not None:
                os.close(fd)
        self.loop.wait_for_peers({"rig", "controller"}, o.startup_timeout_s, self._preflight)
        loop_started = time.perf_counter()
        self._last_step = self.loop.run()
        if o.mode == "realtime":
            self.loop.wait_last_answers()
        self._loop_wall_s = time.perf_counter() - loop_started

    def _progress(self, k: int) -> None:
        self._last_step = k
        if not self.options.progress or k % 6 or self.loop is None:
            return
        s = self.scenario
        t_s = k * s.period_s
        bar = "#" * int(30 * k / max(1, s.steps))
        x = self.loop.ev.data.position_mm.get(k)
        err = "" if x is None else f"e = {x - s.reference_mm(t_s):+8.3f} mm"
        print(
            f"\r[{bar:<30}] {t_s:6.1f}/{s.duration_s:.1f} s  {err}",
            end="",
            flush=True,
            file=sys.stderr,
        )

    def _finish(self) -> None:
        """Stop the nodes, close the bus; never raises (a second Ctrl-C is recorded)."""
        try:
            if self.loop is not None and self.bus is not None:
                self.loop.stop()
        except KeyboardInterrupt:
            self.interrupted = True
        except Exception as err:  # the bus may be what failed
            LOG.warning("stopping the run: %s", err)
        finally:
            nodes_mod.wait_all(self.nodes, 2.0)
            self.exit_codes = {n.name: n.poll() for n in self.nodes}
            if self.bus is not None:
                with contextlib.suppress(Exception):
                    self.bus_report = bus_mod.bus_report(self.bus)
                with contextlib.suppress(Exception):
                    self.bus.shutdown()
            if self.mesh is not None:
                with contextlib.suppress(Exception):
                    self.mesh.close()

    # -- results ------------------------------------------------------------------------------

    def _summary_base(self) -> dict[str, Any]:
        s, o = self.scenario, self.options
        return {
            **self.provenance,
            "scenario": s.name,
            "description": s.description,
            "controller": o.controller,
            "rig": s.rig,
            "rig_source": o.rig,
            "bus": self.bus_spec,
            "mode": o.mode,
            "seed": o.seed,
            "period_s": s.period_s,
            "duration_s": s.duration_s,
            "folder": str(self.folder),
            "metrics": {},
        }

    def _judge(self) -> tuple[dict[str, Any], str, list[str], dict[str, Any]]:
        if self.loop is None or self.recorder is None:
            problems = list(self.problems) or [("error", "the run never started")]
            outcome, reasons = judge(
                compute_metrics(np.zeros(0), np.zeros(0)),
                self.scenario.expect,
                Findings(problems=tuple(problems)),
            )
            return {}, outcome, reasons, {}
        return judge_run(
            self.scenario,
            self.loop,
            self.recorder,
            self.bounds,
            self.folder,
            realtime=self.options.mode == "realtime",
            last_step=self._last_step,
            problems=self.problems,
            bus_report=self.bus_report,
        )

    def _summary(self, wall_s: float) -> dict[str, Any]:
        s = self.scenario
        try:
            metrics, outcome, reasons, sections = self._judge()
        except Exception as err:  # judging must never lose the outcome
            LOG.error("judging the run failed\n%s", traceback.format_exc())
            metrics, outcome, sections = {}, "error", {}
            reasons = [text for _, text in self.problems] + [
                f"bench internal error while judging: {type(err).__name__}: {err}"
            ]
        steps_run = self._last_step + 1
        sim_s = max(0, self._last_step) * s.period_s
        loop_wall = self._loop_wall_s or wall_s
        summary = self._summary_base()
        summary.update(
            {
                "steps": steps_run,
                "wall_s": round(wall_s, 4),
                "loop_wall_s": round(loop_wall, 4),
                "realtime_factor": round(sim_s / loop_wall, 2) if loop_wall > 0 else None,
                "metrics": metrics,
                **sections,
                "processes": {
                    n.name: {
                        "pid": n.pid,
                        "exit_code": self.exit_codes.get(n.name),
                        "died_at_step": next(
                            (d.step for d in self.loop.deaths if d.node == n.name), None
                        )
                        if self.loop is not None
                        else None,
                    }
                    for n in self.nodes
                },
                "interrupted": self.interrupted,
            }
        )
        summary = with_outcome(summary, outcome, reasons)
        if self.recorder is not None:
            if self.recorder.rerun is not None:  # the viewer's verdict panel
                with contextlib.suppress(Exception):
                    self.recorder.rerun.log_summary(summary)
            with contextlib.suppress(Exception):
                self.recorder.close()
            folder_mod.trim_partial_line(self.folder / "can.log")
        summary["files"] = sorted(p.name for p in self.folder.iterdir() if p.suffix != ".tmp")
        return summary


def run_scenario(scenario: Scenario, options: RunOptions) -> RunResult:
    """Run ``scenario`` and return where it landed and its summary."""
    return BenchRun(scenario, options).execute()
