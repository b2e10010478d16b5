"""One bench run: start the rig and the controller, drive the clock and the scenario, record, judge.

The jobs live in their own modules: :mod:`bench.run.loop` (the clock, lockstep by evidence,
realtime), :mod:`bench.run.sync_loop` and :mod:`bench.run.inprocess` (lockstep on the in-process
switchboard), :mod:`bench.run.evidence` (what the frames prove), :mod:`bench.run.series` and
:mod:`bench.run.metrics` (the bench's own judgement), :mod:`bench.run.results` and
:mod:`bench.record.summary` (the summary), :mod:`bench.record.folder` (run folder, channel),
:mod:`bench.run.node_setup` (inputs and node wiring) and :mod:`bench.run.nodes` (the node
processes and threads). This module ties them together so that
every exit path — a bad input, a dead or silent node, Ctrl-C, SIGTERM, a full disk, a bug — ends
with an outcome in ``summary.json``, every file readable and no node left running.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import signal
import sys
import threading
import time
import traceback
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can

from bench.record import folder as folder_mod
from bench.record.provenance import provenance
from bench.record.recorder import Recorder
from bench.record.summary import with_outcome
from bench.run import node_setup as run_nodes
from bench.run import nodes as nodes_mod
from bench.run import results as run_results
from bench.run.inprocess import Switchboard, bench_bus
from bench.run.loop import BenchLoop, RunAbortError
from bench.run.metrics import SETTLE_BAND_MM, SITE_TOLERANCE_MM
from bench.run.options import CONTROLLERS as CONTROLLERS  # re-exported, as RunOptions
from bench.run.options import MODES as MODES
from bench.run.options import RIGS as RIGS
from bench.run.options import RunOptions, realtime_profile
from bench.run.results import RunResult
from bench.run.sync_loop import SyncLoop
from bench.run.wall_loop import WallClockLoop
from bench.scenario.fault_tables import check_faults
from bench.scenario.load import Scenario
from bench.scenario.rigfile import load_bounds
from protocol import bus as bus_mod
from protocol import codec, realtime
from protocol.errors import ConfigError

LOG = logging.getLogger(__name__)

#: summary.json "security" / "alone_on_bus": how the run knew that no other bench was on its bus
ALONE_OWN_MESH = "its own zenoh mesh"
ALONE_LISTENED = "no other bench heard before sending"
START_TOLERANCE_MM = 0.5  # --rig external: how far from the scenario's start the rig may be


class Terminated(BaseException):
    """SIGTERM arrived (a BaseException, so that no ``except Exception`` swallows it)."""


@contextlib.contextmanager
def _stop_signals_raise() -> Iterator[None]:
    """SIGTERM raises :class:`Terminated`, SIGINT ``KeyboardInterrupt``, whatever the parent set:
    a bench started as a background job of a script inherits SIGINT ignored, and a campaign
    stops a cell with SIGINT first."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    fired: list[int] = []

    def handler(signum: int, _frame: object) -> None:
        if not fired:  # once: the clean-up after it must not be interrupted again
            fired.append(signum)
            raise KeyboardInterrupt() if signum == signal.SIGINT else Terminated()
        LOG.warning("signal %d while the run ends: the outcome is being written", signum)

    old = signal.signal(signal.SIGTERM, handler)
    old_int = signal.signal(signal.SIGINT, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)
        signal.signal(signal.SIGINT, old_int)


class BenchRun:
    """Runs ``scenario`` with ``options``; :meth:`execute` returns the :class:`RunResult`."""

    def __init__(self, scenario: Scenario, options: RunOptions) -> None:
        self.scenario = scenario
        self.options = options
        self.rt_profile = realtime_profile(scenario, options)  # refused here: nothing made yet
        self.rt_applied: realtime.Applied | None = None
        self.provenance = provenance()  # started_at, command, version, commit, DBC sha256
        self.run_id = folder_mod.new_run_id()
        self.bus_spec = folder_mod.resolve_bus(options.bus, self.run_id)
        bus_mod.check_bus_spec(self.bus_spec)
        if scenario.faults:
            check_faults(scenario.faults, scenario.source or "faults")
        options.check_steps(scenario.steps, scenario.period_s)
        self.lock = folder_mod.FolderLock(Path("."))  # held from here to the end of the run
        self.folder = folder_mod.run_folder(
            scenario.name,
            options.controller,
            options.out,
            overwrite=options.overwrite,
            lock=self.lock,
        )
        self.summary_file = folder_mod.SummaryFile(self.folder)
        self.db = codec.load()
        self.nodes: list[nodes_mod.Node] = []
        self.problems: list[tuple[str, str]] = []
        self.interrupted = False
        self.bus: can.BusABC | None = None
        self.recorder: Recorder | None = None
        self.loop: BenchLoop | None = None
        self.board: Switchboard | None = None  # the in-process switchboard (synchronous runs)
        self.exit_codes: dict[str, int | None] = {}
        self.inputs: run_nodes.Inputs | None = None
        self.last_step = -1
        self.loop_wall_s: float | None = None
        self.loop_cpu_s: float | None = None  # CPU time of this process in the step loop
        self.mesh: Any = None  # the run's private zenoh mesh (protocol.bus.make_run_mesh)
        self.bus_report: dict[str, Any] | None = None
        self.alone_on_bus: str | None = None  # how the run knew no other bench was on its bus

    # -- set-up -------------------------------------------------------------------------------

    def _write_inputs(self) -> Path:
        """The run's input files (:func:`bench.run.node_setup.write_inputs`); the emulator's rig
        file."""
        self.inputs = run_nodes.write_inputs(
            self.scenario, self.options, self.folder, in_process=self._in_process
        )
        return self.inputs.rig_file

    @property
    def _in_process(self) -> bool:
        return bus_mod.parse_bus_spec(self.bus_spec).interface == "virtual"

    @property
    def synchronous(self) -> bool:
        """The nodes run on the in-process switchboard, in this thread
        (:mod:`bench.run.inprocess`)."""
        return run_nodes.synchronous(self.bus_spec, self.options, self.inputs)

    @property
    def node_runner(self) -> str:
        """How the nodes run: ``switchboard`` (this thread), ``threads`` or ``processes``."""
        if not self._in_process:
            return "processes"
        return "switchboard" if self.synchronous else "threads"

    def _node_bus(self, role: str) -> str:
        return run_nodes.role_bus(self.bus_spec, self.inputs, self.options.seed, role)

    def _make_nodes(self, rig_file: Path) -> list[nodes_mod.Node]:
        assert self.inputs is not None and self.inputs.rig_file == rig_file
        plans = run_nodes.plans(
            self.scenario, self.options, self.folder, self.inputs, self.bus_spec
        )
        if self.synchronous:
            self.board = Switchboard(bus_mod.parse_bus_spec(self.bus_spec).channel or "")
            return run_nodes.sync_nodes(self.board, plans)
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
        """The run; every way it ends leaves an outcome in ``summary.json`` (the lock on the
        folder is released last). A bad input found before anything started is a ConfigError
        (exit 2, no summary): no run took place."""
        try:
            return self._execute()
        finally:
            self.lock.release()

    def _execute(self) -> RunResult:
        o = self.options
        started = time.perf_counter()
        with _stop_signals_raise():
            try:
                self._reserve_summary()
                # the inputs first: a bad one is one ConfigError line (exit 2) before any node
                rig_file = self._write_inputs()
                LOG.info(
                    "start-up: %s with %s, %s on %s, seed %s, %d steps of %g ms; folder %s",
                    self.scenario.name,
                    o.controller,
                    o.mode,
                    self.bus_spec,
                    o.seed,
                    self.scenario.steps,
                    self.scenario.period_s * 1e3,
                    self.folder,
                )
                self.bounds = load_bounds(rig_file)
                self.nodes = self._make_nodes(rig_file)
            except ConfigError:
                with contextlib.suppress(OSError):
                    self.summary_file.path.unlink()
                raise
            except BaseException as err:  # SIGINT, SIGTERM or a full disk before the start
                self._note_problem(err)
            else:
                try:
                    self.summary_file.reserve(self._running_summary())
                    if self.rt_profile is not None:  # its zenoh and rerun threads inherit it
                        self.rt_applied = realtime.apply(self.rt_profile)
                    self._run()
                except BaseException as err:
                    self._note_problem(err)
            finally:
                self._finish()  # the stop under the profile still: the nodes keep theirs
                if self.rt_applied is not None:
                    realtime.undo(self.rt_applied)
            summary = run_results.final_summary(self, time.perf_counter() - started)
            with contextlib.suppress(OSError):
                self.summary_file.write(summary)
        if o.progress:
            print(file=sys.stderr)
        return RunResult(self.folder, summary)

    def _running_summary(self) -> dict[str, Any]:
        """summary.json while the run is under way: ``running``, and who runs it (``pid`` and
        its start time: ``bench runs`` tells a live run from a dead one)."""
        return {
            **with_outcome(run_results.summary_base(self), "running", []),
            "pid": os.getpid(),
        }

    def _reserve_summary(self) -> None:
        """``running`` in summary.json from the start (the inputs are not written yet)."""
        self.summary_file.reserve(self._running_summary())

    def _note_problem(self, err: BaseException) -> None:
        """How the run ended early, as one reason (a bug of the bench: with its traceback in
        the log). Anything else than these propagates (SystemExit, GeneratorExit)."""
        if isinstance(err, RunAbortError):
            self.problems.append((err.outcome, err.reason))
        elif isinstance(err, ConfigError):
            self.problems.append(("config-error", str(err)))
        elif isinstance(err, KeyboardInterrupt):
            self.interrupted = True
            self.problems.append(("error", f"interrupted by the user (SIGINT) {self._when()}"))
        elif isinstance(err, Terminated):
            self.interrupted = True
            self.problems.append(("error", f"terminated (SIGTERM) {self._when()}"))
        elif isinstance(err, OSError):
            self.problems.append(("error", f"the bench cannot write the run: {err}"))
        elif isinstance(err, Exception):  # a bug of the bench: the run is invalid, and says why
            LOG.error("bench internal error\n%s", traceback.format_exc())
            self.problems.append(("error", f"bench internal error: {type(err).__name__}: {err}"))
        else:
            raise err

    def _when(self) -> str:
        if self.loop is None or not self.loop.sent:
            return "before the run started"
        return f"at step {self._step_now()}"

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
        if self.mesh is not None:
            LOG.info("mesh: %s, hub %s (this process)", self.bus_spec, self.mesh.mesh.endpoint)
        if self.board is not None:
            self.board.open()
            self.bus = bench_bus(self.board, self._node_bus("bench"))
        else:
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
            steps=s.steps,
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
        channel = bus_mod.parse_bus_spec(self.bus_spec).channel
        if self.board is not None:
            self.loop = SyncLoop(
                s,
                self.bus,
                self.recorder,
                board=self.board,
                nodes=[],
                peer_timeout_s=o.peer_timeout_s,
                on_step=self._progress,
                channel=channel,
            )
        else:
            self.loop = WallClockLoop(
                s,
                self.bus,
                self.recorder,
                mode=o.mode,
                nodes=[],
                peer_timeout_s=o.peer_timeout_s,
                on_step=self._progress,
                channel=channel,
            )
            self.loop.rt = self.rt_applied
        self.loop.ev.diag_every = self.loop.heartbeat_every = o.diag_every
        if self.mesh is None:  # before anything is sent or started
            self.loop.listen_for_other_bench()
            self.alone_on_bus = ALONE_LISTENED
        else:  # make_run_mesh refused the channel if another run held it, and only this
            # process holds the bench's credential: every node's bus, this one's too, drops a
            # bench frame that another session sent (sender binding), so none can be heard here
            self.alone_on_bus = ALONE_OWN_MESH
        self.loop.nodes = self.nodes
        for node in self.nodes:
            fd = None
            if self.mesh is not None and isinstance(node, nodes_mod.ProcessNode):
                node.env, fd = self.mesh.child_secret(node.name)
                node.pass_fds = (fd,)
            node.start()
            LOG.info("node %s started (%s)", node.name, type(node).__name__)
            if fd is not None:
                os.close(fd)
        self.loop.wait_for_peers({"rig", "controller"}, o.startup_timeout_s, self._preflight)
        if self.recorder.rerun is not None:  # opened meanwhile; failing to, the run ends here
            self.recorder.rerun.wait_open()
        LOG.info("nodes answered: rig and controller are up; stepping")
        loop_started, cpu_started = time.perf_counter(), time.process_time()
        self.last_step = self.loop.run()
        LOG.info("last step %d sent and answered", self.last_step)
        if o.mode == "realtime":
            self.loop.wait_last_answers()
        self.loop_wall_s = time.perf_counter() - loop_started
        self.loop_cpu_s = time.process_time() - cpu_started

    def _progress(self, k: int) -> None:
        self.last_step = k
        if k and k % max(1, self.scenario.steps // 4) == 0:  # step milestones at -v
            LOG.info(
                "step %d of %d (t = %.2f s)", k, self.scenario.steps, k * self.scenario.period_s
            )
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
        except Exception as err:  # the bus (or the disk) may be what failed: said once already
            LOG.log(
                logging.DEBUG if self.problems else logging.WARNING, "stopping the run: %s", err
            )
        finally:
            nodes_mod.wait_all(self.nodes, 2.0)
            self.exit_codes = {n.name: n.poll() for n in self.nodes}
            if self.bus is not None:
                with contextlib.suppress(Exception):
                    self.bus_report = {
                        **bus_mod.bus_report(self.bus),
                        "alone_on_bus": self.alone_on_bus,
                    }
                with contextlib.suppress(Exception):
                    self.bus.shutdown()
            if self.mesh is not None:
                with contextlib.suppress(Exception):
                    self.mesh.close()
            if self.board is not None:
                self.board.shutdown()


def run_scenario(scenario: Scenario, options: RunOptions) -> RunResult:
    """Run ``scenario`` and return where it landed and its summary."""
    return BenchRun(scenario, options).execute()
