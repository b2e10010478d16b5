"""The realtime profile (``--rt``): refused in one line without the privilege, in force in every
party when granted, nothing blocking on the step's path, and the blame of a stall on whoever
stalled. Real processes, real signals, the real kernel's scheduler."""

from __future__ import annotations

import os
import resource
import shutil
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import psutil
import pytest

from bench.record import recorder as recorder_mod
from bench.record import viz
from bench.run import wall_loop
from bench.run.options import RunOptions, realtime_profile
from bench.run.runner import run_scenario
from bench.scenario.load import load_scenario
from bench.scenario.parse import parse_scenario
from protocol import realtime
from protocol.errors import ConfigError, ScenarioError
from tests import support

PRIVILEGED = realtime.missing_privilege() is None
needs_rt = pytest.mark.skipif(not PRIVILEGED, reason=f"{realtime.missing_privilege()}")
SETPRIV = shutil.which("setpriv")
#: the realtime runs of these tests run under the profile where it is granted: a loaded
#: machine (other work, busy loops) then neither skips nor fails them
RT = ("--rt",) if PRIVILEGED else ()


def _unprivileged() -> None:
    """In the child, before exec: no real-time priority by limit (RLIMIT_RTPRIO 0)."""
    resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))


def _without_sys_nice(*argv: str) -> subprocess.CompletedProcess[str]:
    """``argv`` with CAP_SYS_NICE out of every set (root, but not permitted real-time)."""
    assert SETPRIV is not None
    return subprocess.run(
        [SETPRIV, "--inh-caps=-all", "--bounding-set=-sys_nice", *argv],
        capture_output=True,
        text=True,
        env=support.env(),
        cwd=support.REPO,
        timeout=120,
        stdin=subprocess.DEVNULL,
        preexec_fn=_unprivileged,
        check=False,
    )


# -- the refusal ----------------------------------------------------------------------------------


@pytest.mark.skipif(SETPRIV is None, reason="needs setpriv (util-linux) to drop CAP_SYS_NICE")
def test_rt_without_the_privilege_is_one_line_naming_it_and_exit_2(tmp_path: Path) -> None:
    out = tmp_path / "run"
    done = _without_sys_nice(
        sys.executable, "-m", "bench", "run", "exp1", "--mode", "realtime", "--rt",
        "--bus", "zenoh", "--out", str(out), "--quiet", "--no-report",
    )  # fmt: skip
    assert done.returncode == 2, done.stdout + done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    line = lines[0]
    assert "no CAP_SYS_NICE" in line and "RLIMIT_RTPRIO 0" in line, line
    assert "setcap cap_sys_nice" in line and "LimitRTPRIO" in line, line  # how to grant it
    assert "Traceback" not in done.stderr
    assert not out.exists()  # refused before anything was made: no silent fallback ran


@pytest.mark.skipif(SETPRIV is None, reason="needs setpriv (util-linux) to drop CAP_SYS_NICE")
@pytest.mark.parametrize("module", ["rig_emulator", "controller"])
def test_a_node_given_rt_without_the_privilege_refuses_in_one_line(module: str) -> None:
    args = ["--rig", "lab"] if module == "rig_emulator" else []
    done = _without_sys_nice(sys.executable, "-m", module, *args, "--bus", "virtual", "--rt", "50")
    assert done.returncode == 2, done.stdout + done.stderr
    assert "--rt: not permitted to use SCHED_FIFO priority 50" in done.stderr, done.stderr
    assert "Traceback" not in done.stderr


def test_an_rt_budget_of_zero_is_named_with_the_sysctl_to_grant_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    budget = tmp_path / "sched_rt_runtime_us"
    budget.write_text("0\n")
    monkeypatch.setattr(realtime, "RT_RUNTIME_FILE", budget)
    why = realtime.missing_privilege(60)
    assert why is not None and "sched_rt_runtime_us" in why and "sysctl" in why, why
    with pytest.raises(ConfigError, match="real-time budget is 0"):
        realtime.apply(realtime.RealtimeProfile(60))
    assert os.sched_getscheduler(0) == os.SCHED_OTHER  # nothing was applied


def test_rt_is_refused_in_lockstep_and_cpus_needs_rt() -> None:
    scenario = load_scenario("exp1")
    with pytest.raises(ConfigError, match="--rt is for --mode realtime"):
        realtime_profile(scenario, RunOptions(rt=True))
    with pytest.raises(ConfigError, match="--cpus is part of the realtime profile"):
        realtime_profile(scenario, RunOptions(mode="realtime", cpus=(0,)))
    assert realtime_profile(scenario, RunOptions(mode="realtime")) is None


@pytest.mark.parametrize(
    ("text", "named"),
    [("x", "expected cores like 0,1"), ("4096", "is not a core"), ("1-0", "not a range"),
     ("0,0", "named twice")],
)  # fmt: skip
def test_bad_cpus_are_one_line_with_the_valid_cores(text: str, named: str) -> None:
    with pytest.raises(ConfigError, match=named):
        realtime.parse_cpus(text)
    usable = realtime.usable_cpus()
    assert realtime.parse_cpus(f"{usable[0]}-{usable[-1]}") == usable


def test_bench_run_cpus_refuses_a_core_it_may_not_use() -> None:
    done = support.bench("run", "exp1", "--mode", "realtime", "--rt", "--cpus", "999")
    assert done.returncode == 2, done.stderr
    assert "999" in done.stderr and "may use" in done.stderr and "Traceback" not in done.stderr


def test_the_scenario_realtime_table_is_checked_and_kept() -> None:
    base = support.scenario_toml("rtkey", final_error_mm_max=None)
    scenario = parse_scenario(base + "[realtime]\nrt = true\ncpus = [0]\n", "rt.toml")
    assert scenario.rt and scenario.rt_cpus == (0,)
    again = parse_scenario(scenario.to_toml(), "again.toml")
    assert again.rt and again.rt_cpus == (0,)
    assert not parse_scenario(base, "plain.toml").rt
    with pytest.raises(ScenarioError, match=r"realtime\.rt.*true or false"):
        parse_scenario(base + "[realtime]\nrt = 1\n", "bad.toml")
    with pytest.raises(ScenarioError, match=r"realtime\.cpus"):
        parse_scenario(base + "[realtime]\ncpus = 'all'\n", "bad.toml")
    with pytest.raises(ScenarioError, match="nice"):
        parse_scenario(base + "[realtime]\nnice = 1\n", "bad.toml")
    with pytest.raises(ConfigError, match="--rt is for --mode realtime"):
        realtime_profile(scenario, RunOptions())  # the key asks for --rt: lockstep refuses it


# -- the profile in force ---------------------------------------------------------------------


@needs_rt
def test_applied_is_undone_and_a_thread_it_starts_inherits_it() -> None:
    seen: dict[str, Any] = {}

    def child() -> None:
        seen["inherited"] = realtime.in_force(0)
        realtime.lower_this_thread()
        seen["lowered"] = realtime.in_force(0)

    before = realtime.in_force(0)
    env_before = os.environ.get(realtime.ZENOH_RUNTIME_ENV)
    with realtime.applied(realtime.RealtimeProfile(realtime.CONTROLLER_PRIORITY)) as done:
        assert done is not None and done.policy == "SCHED_FIFO"
        # zenoh's runtime for the sessions to come: the profile's, unless the environment's
        expected_runtime = env_before or realtime.ZENOH_RUNTIME
        assert os.environ[realtime.ZENOH_RUNTIME_ENV] == expected_runtime
        assert done.zenoh_runtime == expected_runtime
        assert realtime.in_force(0)["policy"] == "SCHED_FIFO"
        assert resource.getrlimit(resource.RLIMIT_RTTIME)[1] == int(realtime.RTTIME_HARD_S * 1e6)
        thread = threading.Thread(target=child)  # sleeps at once: never busy at RT priority
        thread.start()
        thread.join(10)
    assert seen["inherited"]["policy"] == "SCHED_FIFO"
    assert seen["inherited"]["priority"] == realtime.CONTROLLER_PRIORITY
    assert seen["lowered"]["policy"] == "SCHED_OTHER"
    assert realtime.in_force(0) == before
    assert os.environ.get(realtime.ZENOH_RUNTIME_ENV) == env_before  # restored


def _scenario_file(tmp_path: Path, name: str, duration_s: float) -> Path:
    """exp1 cut to ``duration_s`` (it settles in about 5.5 s and passes, undisturbed)."""
    path = tmp_path / f"{name}.toml"
    exp1 = load_scenario("exp1")
    scenario = replace(
        exp1,
        name=name,
        duration_s=duration_s,
        speeds=tuple(c for c in exp1.speeds if c.at_s < duration_s),
        loads=tuple(c for c in exp1.loads if c.at_s is None or c.at_s < duration_s),
    )
    path.write_text(scenario.to_toml())
    return path


@needs_rt
@pytest.mark.slow
def test_rt_puts_the_bench_above_its_nodes_and_their_zenoh_threads_inherit(
    tmp_path: Path,
) -> None:
    out = tmp_path / "run"
    done = support.bench(
        "run", str(_scenario_file(tmp_path, "rtprio", 3.0)), "--mode", "realtime", "--rt",
        "--bus", f"zenoh:rt_{uuid.uuid4().hex[:8]}", "--out", str(out), "--quiet",
        "--no-report", timeout_s=180,
    )  # fmt: skip
    assert done.returncode in (0, 1), done.stdout + done.stderr  # judged: a valid run
    timing = support.summary(out)["timing"]
    policy = timing["policy"]
    expected = {
        "bench": realtime.BENCH_PRIORITY,
        "rig": realtime.RIG_PRIORITY,
        "controller": realtime.CONTROLLER_PRIORITY,
    }
    for party, priority in expected.items():
        assert policy[party]["policy"] == "SCHED_FIFO", policy
        assert policy[party]["priority"] == priority, policy
        # zenoh's threads (opened after the profile) run at the party's priority
        assert policy[party]["threads"].get(f"SCHED_FIFO {priority}", 0) >= 4, policy[party]
        # zenoh's runtime of the profile: one receiving worker thread (zenoh's default is two)
        assert policy[party]["thread_names"].get("rx") == 1, policy[party]
    assert policy["bench"]["zenoh_runtime"] == realtime.ZENOH_RUNTIME
    assert policy["bench"]["memory_locked"] is True
    # the latency's two parts, as the bench saw them: each step had both, and each part is
    # shorter than the whole
    latency, rig, controller = (
        timing[key] for key in ("command_latency_ms", "rig_response_ms", "controller_response_ms")
    )
    assert rig["n"] == controller["n"] == latency["n"] > 0, timing
    assert 0 < rig["p50"] < latency["p50"] and 0 < controller["p50"] < latency["p50"], timing
    assert rig["max"] <= latency["max"] and controller["max"] <= latency["max"], timing
    gc = timing["gc"]
    assert gc is not None and sum(gc["collections"]) > 0  # collected, in the slack
    assert timing["missed_deadline_steps"] == [] or timing["missed_deadlines"] > 0


# -- nothing blocking on the step's path ------------------------------------------------------


_WATCH: dict[str, Any] = {"thread": None, "in_step": False, "events": []}
_BLOCKING = ("open", "socket.connect", "socket.sendto", "socket.sendmsg", "socket.bind")


def _audit(event: str, args: tuple[Any, ...]) -> None:
    watch = _WATCH
    if watch["in_step"] and event in _BLOCKING and threading.get_ident() == watch["thread"]:
        watch["events"].append((event, repr(args)[:120]))


@pytest.fixture
def step_watch(monkeypatch: pytest.MonkeyPatch) -> Iterator[dict[str, Any]]:
    """Marks the bench's thread inside a realtime step; records the audit events ``open`` and
    socket sends there, and which thread writes the CAN log and calls rerun."""
    if not getattr(sys, "_shield_hil_step_audit", False):
        sys.addaudithook(_audit)  # cannot be removed: it records only while a test watches
        sys._shield_hil_step_audit = True  # type: ignore[attr-defined]
    writes: list[tuple[int, bool]] = []  # (thread, inside a step of the bench's thread)
    original_step = wall_loop.WallClockLoop._step

    def step(self: wall_loop.WallClockLoop, k: int) -> None:
        _WATCH["in_step"] = True
        try:
            original_step(self, k)
        finally:
            _WATCH["in_step"] = False

    def noted(fn: Any) -> Any:
        def call(*args: Any, **kwargs: Any) -> Any:
            writes.append((threading.get_ident(), _WATCH["in_step"]))
            return fn(*args, **kwargs)

        return call

    class WatchedFile:
        def __init__(self, file: Any) -> None:
            self._file = file
            self.write = noted(file.write)
            self.flush = noted(file.flush)

        def __getattr__(self, name: str) -> Any:
            return getattr(self._file, name)

    original_init = recorder_mod.CanLog.__init__

    def init(self: recorder_mod.CanLog, *args: Any, **kwargs: Any) -> None:
        original_init(self, *args, **kwargs)
        self._file = WatchedFile(self._file)  # type: ignore[assignment]
        self._writer.file = self._file

    monkeypatch.setattr(wall_loop.WallClockLoop, "_step", step)
    monkeypatch.setattr(recorder_mod.CanLog, "__init__", init)
    for name in ("columns", "event", "step_done", "flush"):
        monkeypatch.setattr(viz.RerunRecording, name, noted(getattr(viz.RerunRecording, name)))
    _WATCH.update(thread=threading.get_ident(), in_step=False, events=[])
    try:
        yield {"writes": writes, "events": _WATCH["events"]}
    finally:
        _WATCH.update(thread=None, in_step=False)


def test_the_realtime_step_path_opens_no_file_and_writes_none(
    tmp_path: Path, step_watch: dict[str, Any]
) -> None:
    scenario = replace(load_scenario("exp1"), duration_s=2.4)
    result = run_scenario(  # under --rt where granted: a loaded machine must not fail it
        scenario,
        RunOptions(out=tmp_path / "run", mode="realtime", record_rrd=True, rt=PRIVILEGED),
    )
    assert result.summary["steps"] == 31, result.summary["reasons"]
    bench_thread = _WATCH["thread"] if _WATCH["thread"] else threading.get_ident()
    writes = step_watch["writes"]
    assert writes, "the CAN log and rerun were never written: the watch saw nothing"
    on_step = [w for w in writes if w[0] == bench_thread and w[1]]
    assert on_step == [], f"{len(on_step)} writes on the bench's thread inside a step"
    assert step_watch["events"] == [], step_watch["events"]
    assert any(w[0] != bench_thread for w in writes)  # the writer thread wrote them
    assert result.summary["frames"]["writer"]["threaded"] is True
    assert result.summary["frames"]["writer"]["dropped"] == {}


def test_a_full_writer_queue_is_counted_and_named_never_waited_on() -> None:
    gate = threading.Event()
    writer = recorder_mod.Writer(threaded=True, maxsize=2)
    writer.submit("can.log", gate.wait)  # the writer's thread is held here
    time.sleep(0.05)  # let it take that one (liveness only: the counts below decide)
    for _ in range(5):
        writer.submit("can.log", lambda: None)  # returns at once although the queue is full
    assert writer.dropped["can.log"] >= 3
    gate.set()
    writer.close()
    assert writer.as_dict()["dropped"]["can.log"] >= 3


def test_a_write_that_fails_in_the_writer_raises_at_the_next_step() -> None:
    writer = recorder_mod.Writer(threaded=True)

    def full_disk() -> None:
        raise OSError(28, "No space left on device")

    writer.submit("can.log", full_disk)
    with pytest.raises(OSError, match="No space left"):
        writer.close()


# -- blame ----------------------------------------------------------------------------------------


def _node(children: list[psutil.Process], module: str) -> psutil.Process:
    """The node process running ``module`` (``python -m bench.run.child PID MODULE ...``)."""
    for proc in children:
        argv = proc.cmdline()
        if "bench.run.child" in argv and module in argv:
            return proc
    raise AssertionError(f"no {module} process among {children}")


@pytest.mark.slow
@pytest.mark.parametrize(
    ("stopped", "module", "outcome", "named"),
    [
        ("rig", "rig_emulator", "error", "the rig was silent"),
        ("controller", "controller", "fail", None),  # the DUT did not answer: its failure
        ("bench", "bench", "error", "the bench overran"),  # the clock itself stalled
    ],
)
def test_a_stopped_node_in_realtime_is_blamed_on_who_stopped(
    tmp_path: Path, stopped: str, module: str, outcome: str, named: str | None
) -> None:
    out = tmp_path / "run"
    bench = support.popen_bench(
        "run", str(_scenario_file(tmp_path, f"stop_{stopped}", 14.0)), "--mode", "realtime",
        "--bus", f"zenoh:stop_{uuid.uuid4().hex[:8]}", "--out", str(out), "--quiet",
        "--no-report", "--no-rrd", *RT,
    )  # fmt: skip
    proc = None
    try:
        children = support.wait_under_way(bench, out, size=20_000)
        proc = psutil.Process(bench.pid) if module == "bench" else _node(children, module)
        proc.send_signal(signal.SIGSTOP)
        time.sleep(3.0)  # the fault: three seconds stopped
        proc.send_signal(signal.SIGCONT)
        proc = None
        stdout, stderr = bench.communicate(timeout=120)
    finally:
        if proc is not None:
            proc.send_signal(signal.SIGCONT)
        if bench.poll() is None:
            bench.kill()
            bench.communicate()
    s = support.summary(out)
    assert s["outcome"] == outcome, s["reasons"]
    assert bench.returncode == {"error": 3, "fail": 1}[outcome], stdout + stderr
    stalls = [x for x in s["timing"]["stalls"] if x["node"] == stopped]
    if stopped != "bench":  # the bench is who listens: it names its own stall as an overrun
        assert stalls and (stalls[0]["silent_s"] is None or stalls[0]["silent_s"] >= 2.0), s
    if named is not None:
        assert any(named in r for r in s["reasons"]), s["reasons"]
        assert not any("the controller" in r and "Fault" in r for r in s["reasons"])
        assert not any("silent" in r for r in s["reasons"] if stopped == "bench"), s[
            "reasons"
        ]  # the nodes went on: a stalled bench blames neither of them
    else:
        assert not any("the rig was silent" in r for r in s["reasons"]), s["reasons"]
