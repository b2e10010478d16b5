"""One bench run: start the rig and the controller, drive the clock and the scenario, record, judge.

The bench is the clock master (DESIGN.md). Each step ``k`` it sends the soil load (``LoadCmd``),
the operator set-point, ``BenchSync(k)`` and its heartbeat, then waits:

- **lockstep**: until ``ThrustCmd(k)`` has arrived (or ``step_timeout_s`` of wall clock passed:
  the step counts as missed and the rig's watchdog, which counts steps, does the rest);
- **realtime**: until the next multiple of the period on the wall clock; latency of every command
  and jitter of every sync are measured.

Whatever happens — a node dies, the user presses Ctrl-C — the run folder ends with every file
readable and ``summary.json`` saying what happened.
"""

from __future__ import annotations

import importlib
import json
import os
import sys
import time
import uuid
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import can
import numpy as np

from bench import node_inputs
from bench import nodes as nodes_mod
from bench.fault_tables import check_faults
from bench.metrics import compute_metrics, judge
from bench.recorder import Recorder
from bench.scenario import Scenario, faults_to_toml
from protocol import bus as bus_mod
from protocol import codec
from protocol.bus_faults import parse_bus_faults
from protocol.errors import ConfigError

CONTROLLERS = ("lugre", "lugre-tuned", "lugre-limited", "baseline", "baseline-limited",
               "pid")
MODES = ("lockstep", "realtime")
RIGS = ("emulated", "external")
REPO_RECORDINGS = Path.cwd() / "recordings"
POST_FAULT_STEPS = 10
SYNC_ECHO_S = 0.05  # the bus echoes our own frame at once; none by then: it was lost
SHORT_GRACE_S = 0.6  # lockstep wait once the controller stopped answering (> the rig's hold)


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
    step_timeout_s: float = 2.0
    startup_timeout_s: float = 60.0
    command_latency_s: float = 0.0
    progress: bool = False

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
        if self.step_timeout_s <= 0:
            raise ConfigError(f"step_timeout_s = {self.step_timeout_s} must be > 0")
        if self.command_latency_s < 0:
            raise ConfigError(f"command_latency_s = {self.command_latency_s} must be >= 0")
        if bus_mod.is_real_interface(self.bus) and not self.arm:  # also rejects a bad spec
            raise ConfigError(
                f"--bus {self.bus} is a real CAN interface: nothing is sent to it without --arm "
                "(pass --arm once the rig is ready; in pytest, --hil-arm)")


@dataclass
class RunResult:
    folder: Path
    summary: dict[str, Any]

    @property
    def verdict(self) -> str:
        return str(self.summary["verdict"])

    @property
    def exit_code(self) -> int:
        if self.verdict == "pass":
            return 0
        codes = [p.get("exit_code") for p in self.summary.get("processes", {}).values()]
        return 2 if 2 in codes else 1  # a node that exits 2 refused its configuration


@dataclass
class _Live:
    """What the bench knows during the run."""

    step: int = 0
    last_thrust_step: int = -1
    last_feedback_step: int = -1
    last_position_mm: float | None = None
    peers: dict[str, str] = field(default_factory=dict)  # node -> last NodeState
    sync_sent_at: dict[int, float] = field(default_factory=dict)
    latency_ms: dict[int, float] = field(default_factory=dict)
    jitter_ms: dict[int, float] = field(default_factory=dict)
    missed_steps: int = 0
    missed_steps_in_row: int = 0
    sync_on_bus: int = -1  # last BenchSync the bus echoed back (a lost one never echoes)
    rig_answered: int = -1  # last step whose RigPressures arrived
    controller_answered: int = -1  # last step whose diagnostics arrived (its ThrustCmd maybe lost)
    safe_stop_step: int | None = None
    safe_stop_reason: str | None = None
    deaths: list[nodes_mod.Death] = field(default_factory=list)
    dut_fault: str | None = None  # the controller latched Fault: the DUT's own failure
    sent: int = 0
    received: int = 0


def _resolve_bus(spec: str) -> str:
    parsed = bus_mod.parse_bus_spec(spec)
    if parsed.interface == "virtual" and spec.strip() in ("virtual", "virtual:"):
        return f"virtual:shield_hil_{uuid.uuid4().hex[:8]}"  # private to this run
    return str(parsed)


def _run_folder(scenario: Scenario, options: RunOptions) -> Path:
    if options.out is not None:
        folder = Path(options.out)
    else:
        stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
        law = options.controller.replace(":", "_").replace("/", "_")
        folder = REPO_RECORDINGS / f"{stamp}_{scenario.name}_{law}"
        n = 1
        while folder.exists():
            n += 1
            folder = REPO_RECORDINGS / f"{stamp}_{scenario.name}_{law}_{n}"
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def _write_json(path: Path, data: dict[str, Any]) -> None:
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(data, indent=2, default=str) + "\n")
    os.replace(tmp, path)


class BenchRun:
    """Runs ``scenario`` with ``options``; :meth:`execute` returns the :class:`RunResult`."""

    def __init__(self, scenario: Scenario, options: RunOptions) -> None:
        self.scenario = scenario
        self.options = options
        self.bus_spec = _resolve_bus(options.bus)
        self.folder = _run_folder(scenario, options)
        self.live = _Live()
        self.db = codec.load()
        self.tx = codec.Transmitter(self.db)
        self.nodes: list[nodes_mod.Node] = []
        self.problems: list[str] = []
        self.interrupted = False
        self.ended_early: str | None = None
        self._hb_alive = -1
        self._stopping = False
        self._rig_faults_path: Path | None = None
        self._bus_faults_path: Path | None = None
        self.mesh: Any = None  # the run's private zenoh mesh (protocol.bus.make_run_mesh)

    # -- set-up -------------------------------------------------------------------------------

    def _node_args(self) -> tuple[list[str], list[str]]:
        s = self.scenario
        rig_file = node_inputs.write_rig_file(s, self.folder)  # perturbed as the scenario says
        rig_args = ["--rig", str(rig_file), "--bus", self.bus_spec,
                    "--start-position-mm", repr(s.start_position_mm),
                    "--seed", str(self.options.seed),
                    "--latency-s", repr(self.options.command_latency_s), "--exit-on-stop"]
        rig_faults = s.faults.get("rig")
        if rig_faults:
            self._rig_faults_path = self.folder / "rig_faults.toml"
            self._rig_faults_path.write_text("\n".join(faults_to_toml(rig_faults, "faults")) + "\n")
            rig_args += ["--faults", str(self._rig_faults_path)]
        ctl_args = ["--law", self.options.controller,
                    "--datasheet", node_inputs.controller_datasheet(s),  # never the rig file
                    "--bus", self._node_bus("controller"), "--exit-on-stop"]
        rig_args[rig_args.index("--bus") + 1] = self._node_bus("rig")
        for module, args, start in (
                ("rig_emulator", rig_args, self.options.rig == "emulated"),
                ("controller", ctl_args, self.options.controller != "external")):
            if start:  # a bad input is a ConfigError (exit 2) before any node starts
                main = importlib.import_module(f"{module}.cli").main
                node_inputs.check_node(main, args, module)
        return rig_args, ctl_args

    def _write_faults(self) -> None:
        """Record the faults of the run; the bus table goes to every node's bus factory."""
        faults = self.scenario.faults
        if not faults:
            return
        check_faults(faults, self.scenario.source or "faults")
        path = self.folder / "faults.toml"
        path.write_text("\n".join(faults_to_toml(faults, "faults")) + "\n")
        if faults.get("bus"):
            bus_faults = parse_bus_faults(faults["bus"], default_seed=self.options.seed)
            in_process = bus_mod.parse_bus_spec(self.bus_spec).interface == "virtual"
            if in_process and any(n.crash_after_frames >= 0 for n in bus_faults.nodes):
                raise ConfigError("faults.bus.node.crash_after_frames kills a process: it needs "
                                  "a bus between processes (--bus zenoh), not virtual")
            self._bus_faults_path = path

    def _node_bus(self, role: str) -> str:
        """The bus spec for ``role``: the run's bus, plus the fault table when there is one."""
        if self._bus_faults_path is None:
            return self.bus_spec
        p = bus_mod.parse_bus_spec(self.bus_spec)
        extra = (("faults", str(self._bus_faults_path)), ("fault_role", role),
                 ("fault_seed", str(self.options.seed)))
        return str(bus_mod.BusSpec(p.interface, p.channel, p.options + extra))

    def _make_nodes(self) -> list[nodes_mod.Node]:
        """The nodes this run starts: threads on the virtual bus, OS processes otherwise."""
        rig_args, ctl_args = self._node_args()
        in_process = bus_mod.parse_bus_spec(self.bus_spec).interface == "virtual"
        wanted = [("rig", "rig_emulator", rig_args, self.options.rig == "emulated"),
                  ("controller", "controller", ctl_args, self.options.controller != "external")]
        made: list[nodes_mod.Node] = []
        for name, module, args, start in wanted:
            if not start:
                continue
            if in_process:
                main = importlib.import_module(f"{module}.cli").main
                made.append(nodes_mod.ThreadNode(name, main, args))
            else:
                made.append(nodes_mod.ProcessNode(name, nodes_mod.python_module(module, args),
                                                  self.folder / f"{name}.log"))
        return made

    # -- bus ----------------------------------------------------------------------------------

    def _send(self, name: str, signals: dict[str, Any]) -> None:
        msg = self.tx.message(name, signals, timestamp=time.time())
        msg.channel = self._channel
        self.bus.send(msg)  # the bus echoes what really went out (after any injected fault)
        self.live.sent += 1

    def _on_frame(self, msg: can.Message) -> None:
        now = time.perf_counter()
        decoded = self.recorder.frame(msg)
        own = getattr(msg, "is_rx", True) is False
        if not own:
            self.live.received += 1
        if decoded is None:
            return
        sig = decoded.signals
        live = self.live
        if "Step" in sig and decoded.name != "BenchSync" \
                and codec.nearest_step(int(sig["Step"]), live.step) > live.step:
            return  # an answer to a step not run yet: garbage that passed the CRC by chance
        if own and decoded.name == "BenchSync":
            live.sync_on_bus = max(live.sync_on_bus, int(sig["Step"]))
        if decoded.name == "RigPressures":
            step = codec.nearest_step(int(sig["Step"]), live.step)
            live.rig_answered = max(live.rig_answered, step)
        elif decoded.name == "ControllerDiag" and sig["DiagMux"] == "State":
            live.controller_answered = max(
                live.controller_answered, codec.nearest_step(int(sig["DiagStep"]), live.step, 16))
        if decoded.name == "ThrustCmd":
            step = codec.nearest_step(int(sig["Step"]), live.step)
            if step > live.last_thrust_step:
                live.last_thrust_step = step
                if step in live.sync_sent_at:
                    live.latency_ms[step] = (now - live.sync_sent_at[step]) * 1e3
        elif decoded.name == "RigFeedback":
            step = codec.nearest_step(int(sig["Step"]), live.step)
            live.last_feedback_step = max(live.last_feedback_step, step)
            live.last_position_mm = float(sig["EncoderPosition"])
            if sig["RigState"] == "SafeStop" and live.safe_stop_step is None:
                live.safe_stop_step = step
                self.recorder.event(step, f"rig entered safe-stop at step {step}")
        elif decoded.name.startswith("Heartbeat_"):
            node = decoded.name.removeprefix("Heartbeat_").lower()
            live.peers[node] = str(sig["NodeState"])
            if node == "controller" and sig["NodeState"] == "Fault" and live.dut_fault is None:
                live.dut_fault = (f"the controller latched Fault ({sig['Reason']}) at step "
                                  f"{live.step}")  # a law that raised, overran, died, or NaN
                self.problems.append(live.dut_fault)
                self.recorder.event(live.step, live.dut_fault, "ERROR")
            if node == "rig" and live.safe_stop_step is not None \
                    and live.safe_stop_reason is None and sig["NodeState"] == "SafeStop":
                live.safe_stop_reason = str(sig["Reason"])

    def _pump(self, until: float, done: Any = None) -> None:
        """Receive frames until wall time ``until`` (perf_counter) or ``done()`` is true."""
        while True:
            if done is not None and done():
                return
            remaining = until - time.perf_counter()
            if remaining <= 0:
                return
            msg = self.bus.recv(timeout=min(remaining, 0.05))
            if msg is not None:
                self._on_frame(msg)
            else:
                self._check_nodes()

    def _check_nodes(self) -> None:
        if self._stopping:
            return  # after BenchSync Stop, nodes are expected to exit
        for node in self.nodes:
            if any(d.node == node.name for d in self.live.deaths):
                continue
            code = node.poll()
            if code is not None:
                death = nodes_mod.Death(node.name, code, self.live.step, time.perf_counter())
                self.live.deaths.append(death)
                at_s = self.live.step * self.scenario.period_s
                text = (f"the {node.name} process died (exit code {code}) at step "
                        f"{self.live.step} (t = {at_s:.2f} s)")
                self.problems.append(text)
                self.recorder.event(self.live.step, text, "ERROR")

    def _dead(self, name: str) -> bool:
        return any(d.node == name for d in self.live.deaths)

    # -- the run ------------------------------------------------------------------------------

    def _wait_for_peers(self) -> bool:
        wanted = {"rig", "controller"}  # an external node must send its heartbeat too
        deadline = time.perf_counter() + self.options.startup_timeout_s
        while time.perf_counter() < deadline:
            self._send("Heartbeat_Bench", self._heartbeat("Ready"))
            self._pump(time.perf_counter() + 0.1, lambda: wanted <= set(self.live.peers))
            self._check_nodes()
            if wanted <= set(self.live.peers):
                return True
            if self.live.deaths:
                return False
        missing = sorted(wanted - set(self.live.peers))
        self.problems.append(
            f"no heartbeat from {', '.join(missing)} within {self.options.startup_timeout_s} s"
        )
        return False

    def _heartbeat(self, state: str, reason: str = "None") -> dict[str, Any]:
        self._hb_alive = (self._hb_alive + 1) % 16
        st = self.recorder.receiver.stats
        return {"NodeState": state, "AliveCounter": self._hb_alive, "Reason": reason,
                "CrcErrors": min(st.crc_errors, 65535),
                "CounterErrors": min(st.counter_errors, 65535),
                "RejectedFrames": min(st.rejected, 65535)}

    def _load_kN(self, k: int) -> float:
        """Soil load for step ``k`` (position triggers use the last encoder reading)."""
        return self.scenario.load_kN(k * self.scenario.period_s, self.live.last_position_mm,
                                     self._triggered)

    def _step(self, k: int, mode: str) -> None:
        s = self.scenario
        live = self.live
        live.step = k
        self.recorder.current_step = k
        t_s = k * s.period_s
        self._send("LoadCmd", {"LoadEnable": 1, "Step": codec.step16(k),
                               "LoadForce": self._load_kN(k)})
        self._send("OperatorSetpoint", {"RunRequest": 1, "DesiredSpeed": s.speed_at(t_s),
                                        "StartPosition": s.trajectory_start_mm})
        now = time.perf_counter()
        live.sync_sent_at[k] = now
        if mode == "realtime":
            live.jitter_ms[k] = (now - (self._t0 + t_s)) * 1e3
        self._send("BenchSync", {"RunMode": "Realtime" if mode == "realtime" else "Lockstep",
                                 "SyncCommand": "Run", "Step": k, "Period": s.period_s * 1e3})
        self._send("Heartbeat_Bench", self._heartbeat("Running"))
        if mode == "lockstep":
            grace = self.options.step_timeout_s
            if self._dead("controller") or self._dead("rig") or live.missed_steps_in_row \
                    or live.peers.get("controller") in ("SafeStop", "Fault"):
                grace = SHORT_GRACE_S  # the controller is not answering: count steps, fast
            self._pump(time.perf_counter() + grace, lambda: self._answered(k))
            if live.last_thrust_step < k:
                live.missed_steps += 1
                live.missed_steps_in_row += 1
            else:
                live.missed_steps_in_row = 0
        else:
            # the command first; then the recorder's batch (~10-20 ms) in the slack of the period,
            # never between the tick and the next BenchSync
            self._pump(self._t0 + t_s + s.period_s, lambda: live.last_thrust_step >= k)
            self.recorder.step_done(k)
            self._pump(self._t0 + t_s + s.period_s)
        self._check_nodes()
        if mode == "lockstep":
            self.recorder.step_done(k)

    def _answered(self, k: int) -> bool:
        """Lockstep: step ``k`` is over — its command came, or it is known to be lost.

        Frames of one sender keep their order, so the controller's diagnostics without its
        ThrustCmd(k), or the rig's RigPressures(k) without its RigFeedback(k), mean the frame was
        lost on the way; waiting longer would only slow the run.
        """
        live = self.live
        if live.last_thrust_step >= k or live.controller_answered >= k:
            return True
        if live.sync_on_bus < k and time.perf_counter() - live.sync_sent_at[k] > SYNC_ECHO_S:
            return True  # BenchSync(k) itself was lost: nobody will answer
        return live.rig_answered >= k and live.last_feedback_step < k

    def _progress(self, k: int) -> None:
        if not self.options.progress or k % 6:
            return
        s = self.scenario
        t_s = k * s.period_s
        frac = k / max(1, s.steps)
        bar = "#" * int(30 * frac)
        err = "" if self.live.last_position_mm is None else \
            f"e = {self.live.last_position_mm - s.reference_mm(t_s):+8.3f} mm"
        print(f"\r[{bar:<30}] {t_s:6.1f}/{s.duration_s:.1f} s  {err}", end="", flush=True,
              file=sys.stderr)

    def execute(self) -> RunResult:
        s = self.scenario
        opts = self.options
        (self.folder / "scenario.toml").write_text(s.to_toml())
        self._write_faults()
        self._triggered: dict[int, float] = {}
        summary = self._summary_base()
        summary.update(verdict="running", failures=[])
        _write_json(self.folder / "summary.json", summary)
        self.nodes = self._make_nodes()
        started = time.perf_counter()
        # a zenoh run gets its own authenticated mesh; the bench's bus is its hub
        self.mesh = bus_mod.make_run_mesh(self.bus_spec, roster=("bench", "rig", "controller"),
                                          started=[n.name for n in self.nodes])
        for node in self.nodes:  # processes before this process opens zenoh or rerun threads
            fd = None
            if self.mesh is not None and isinstance(node, nodes_mod.ProcessNode):
                node.env, fd = self.mesh.child_secret(node.name)
                node.pass_fds = (fd,)
            node.start()
            if fd is not None:
                os.close(fd)
        self.bus = bus_mod.open_bus(self._node_bus("bench"), arm=opts.arm, role="bench",
                                    receive_own_messages=True)
        self._channel = bus_mod.parse_bus_spec(self.bus_spec).channel
        self.recorder = Recorder(self.folder, run_name=f"{s.name} / {opts.controller}",
                                 recording_id=uuid.uuid4().hex, period_s=s.period_s,
                                 rrd=opts.record_rrd, db=self.db,
                                 simulated_time=opts.mode == "lockstep")
        if s.faults:
            self.recorder.event(0, f"faults injected in this run (seed {opts.seed}): "
                                f"{json.dumps(s.faults, sort_keys=True)}", "WARN")
        last_step = -1
        try:
            if self._wait_for_peers():
                self._t0 = time.perf_counter()
                loop_started = self._t0
                end_at: int | None = None
                for k in range(s.steps + 1):
                    self._step(k, opts.mode)
                    last_step = k
                    self._progress(k)
                    if end_at is None and (self._dead("controller") or self._dead("rig")):
                        end_at = k + POST_FAULT_STEPS
                    if end_at is None and self.live.safe_stop_step is not None:
                        end_at = k + POST_FAULT_STEPS  # latched: only an operator re-enables
                        self.ended_early = (f"the rig is in safe-stop since step "
                                            f"{self.live.safe_stop_step}; the run ended "
                                            f"{POST_FAULT_STEPS} steps later")
                    if end_at is not None and k >= end_at:
                        if self.ended_early is None:
                            self.ended_early = f"a node died; the run ended at step {k}"
                            self.problems.append(self.ended_early)
                        break
                self._pump(time.perf_counter() + 0.1)  # diagnostics of the last step
                self._loop_wall_s = time.perf_counter() - loop_started
        except KeyboardInterrupt:
            self.interrupted = True
            self.problems.append(f"interrupted by the user at step {self.live.step}")
        finally:
            self._finish()
        wall_s = time.perf_counter() - started
        summary = self._summary(last_step, wall_s)
        _write_json(self.folder / "summary.json", summary)
        if opts.progress:
            print(file=sys.stderr)
        return RunResult(self.folder, summary)

    def _finish(self) -> None:
        """Stop the nodes, close the bus and the recorder; never raises past a KeyboardInterrupt."""
        self._stopping = True
        try:
            for _ in range(2):
                self._send("BenchSync", {"RunMode": "Lockstep", "SyncCommand": "Stop",
                                         "Step": self.live.step + 1,
                                         "Period": self.scenario.period_s * 1e3})
            self._send("Heartbeat_Bench", self._heartbeat("Ready", "Stopped"))
            deadline = time.perf_counter() + 3.0
            while time.perf_counter() < deadline and any(n.poll() is None for n in self.nodes):
                self._pump(time.perf_counter() + 0.05)
        except KeyboardInterrupt:
            self.interrupted = True
        finally:
            nodes_mod.wait_all(self.nodes, 2.0)
            self.exit_codes = {n.name: n.poll() for n in self.nodes}
            self.bus_report = bus_mod.bus_report(self.bus)
            self.bus.shutdown()
            if self.mesh is not None:
                self.mesh.close()

    # -- results ------------------------------------------------------------------------------

    def _summary_base(self) -> dict[str, Any]:
        s, o = self.scenario, self.options
        return {"scenario": s.name, "description": s.description, "controller": o.controller,
                "rig": s.rig, "rig_source": o.rig, "bus": self.bus_spec, "mode": o.mode,
                "seed": o.seed, "period_s": s.period_s, "duration_s": s.duration_s,
                "folder": str(self.folder)}

    def _series(self, last_step: int) -> dict[str, np.ndarray]:
        n = max(last_step, 0)
        rec = self.recorder
        t = np.arange(n + 1) * self.scenario.period_s
        position = rec.array("RigFeedback.EncoderPosition", n)
        desired = rec.array("ControllerDiag.DesiredPosition", n)
        reference = np.array([self.scenario.reference_mm(x) for x in t])
        # the controller's own trajectory where it reports one; the operator's otherwise
        use = desired if np.isfinite(desired).any() else reference
        error = position - use
        for k in range(n + 1):
            rec.derived("reference_mm", k, float(reference[k]))
            if np.isfinite(error[k]):
                rec.derived("error_mm", k, float(error[k]))
        for k, v in self.live.latency_ms.items():
            rec.derived("command_latency_ms", k, v)
        for k, v in self.live.jitter_ms.items():
            rec.derived("sync_jitter_ms", k, v)
        return {"t": t, "position": position, "error": error,
                "thrust": rec.array("ControllerDiag.ThrustForce", n),
                "saturation": rec.array("ControllerDiag.ThrustSaturation", n),
                "offset": desired - reference}

    def _summary(self, last_step: int, wall_s: float) -> dict[str, Any]:
        s = self.scenario
        series = self._series(last_step)
        self.recorder.close()
        metrics = compute_metrics(series["t"], series["error"], position_mm=series["position"],
                                  thrust_kN=series["thrust"], saturation=series["saturation"],
                                  reference_offset_mm=series["offset"])
        live = self.live
        problems = list(self.problems)
        security = getattr(self, "bus_report", bus_mod.bus_report(self.bus))
        for name, count in sorted(security["foreign_frames"].items()):
            problems.append(f"foreign frames on {name} from session "
                            f"{', '.join(security['foreign_sources'].get(name, ['?']))} "
                            f"({count} dropped)")
        if security["shed_frames"]:
            problems.append(f"the bench's receive queue overflowed: {security['shed_frames']} "
                            "frames shed")
        if last_step >= 0 and live.last_feedback_step < 0:
            problems.append("no rig feedback arrived")
        safe_stop = live.safe_stop_step is not None
        verdict, failures = judge(metrics, s.expect, safe_stop=safe_stop, problems=problems)
        steps_run = last_step + 1
        sim_s = max(0, last_step) * s.period_s
        loop_wall = getattr(self, "_loop_wall_s", wall_s)
        rx = self.recorder.receiver.stats
        node_drops = {  # the nodes' own counts, from their last heartbeat
            node.lower(): {key: int(self.recorder.last.get(f"Heartbeat_{node}.{key}", 0))
                           for key in ("CrcErrors", "CounterErrors", "RejectedFrames")}
            for node in ("Rig", "Controller")
        }
        summary = self._summary_base()
        summary.update({
            "steps": steps_run,
            "wall_s": round(wall_s, 4),
            "loop_wall_s": round(loop_wall, 4),
            "realtime_factor": round(sim_s / loop_wall, 2) if loop_wall > 0 else None,
            "metrics": metrics.as_dict(),
            "frames": {
                "sent": live.sent, "received": live.received,
                "logged": self.recorder.can_log.count,
                "by_message": dict(self.recorder.frames_by_message),
                "dropped": {"bench": rx.as_dict(), **node_drops},
                "missed_steps": live.missed_steps,
            },
            "timing": {"command_latency_ms": _stats(live.latency_ms.values()),
                       "sync_jitter_ms": _stats(live.jitter_ms.values())},
            "security": security,
            "safety": {
                "safe_stop": safe_stop,
                "at_s": None if live.safe_stop_step is None
                else round(live.safe_stop_step * s.period_s, 4),
                "at_step": live.safe_stop_step,
                "reason": live.safe_stop_reason,
            },
            "processes": {
                n.name: {"pid": n.pid, "exit_code": self.exit_codes.get(n.name),
                         "died_at_step": next((d.step for d in live.deaths if d.node == n.name),
                                              None)}
                for n in self.nodes
            },
            "interrupted": self.interrupted,
            "ended_early": self.ended_early,
            "files": sorted(p.name for p in self.folder.iterdir()),
            "verdict": verdict,
            "failures": failures,
        })
        return summary


def _stats(values: Any) -> dict[str, float | None]:
    arr = np.asarray(list(values), dtype=float)
    if arr.size == 0:
        return {"p50": None, "p99": None, "max": None, "n": 0}
    return {"p50": round(float(np.percentile(arr, 50)), 4),
            "p99": round(float(np.percentile(arr, 99)), 4),
            "max": round(float(arr.max()), 4), "n": int(arr.size)}


def run_scenario(scenario: Scenario, options: RunOptions) -> RunResult:
    """Run ``scenario`` and return where it landed and its summary."""
    return BenchRun(scenario, options).execute()
