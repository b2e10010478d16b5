"""Every exit path ends with an outcome: the exit code, ``summary.json``, readable files, no node
left running. Real processes, real signals, a real full disk."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import psutil
import pytest

from bench.pytest_plugin import decoded
from protocol import realtime
from protocol.interfaces.zenoh import mesh as mesh_mod
from tests import support
from tests.support import CommandForks, log_reads, rrd_verifies, summary, wait_under_way


@pytest.mark.slow
def test_sigterm_mid_run_is_an_error_with_every_file_readable_and_no_node_left(
    tmp_path: Path,
) -> None:
    out = tmp_path / "run"
    bench, children = support.realtime_run_under_way(out)
    try:
        bench.send_signal(signal.SIGTERM)
        stdout, stderr = bench.communicate(timeout=120)
    finally:
        if bench.poll() is None:
            bench.kill()
    assert bench.returncode == 3, stdout + stderr
    s = summary(out)
    assert s["outcome"] == "error" and any("SIGTERM" in r for r in s["reasons"]), s["reasons"]
    assert all(p["exit_code"] is not None for p in s["processes"].values())
    _, alive = psutil.wait_procs(children, timeout=10)
    assert alive == []
    rrd_verifies(out)
    assert log_reads(out) > 100


def _suspend_mid_run(out: Path, module: str) -> tuple[int, str, list[psutil.Process]]:
    """A lockstep exp1 over zenoh, ``--peer-timeout-s 2``, with the node process running
    ``module`` stopped (SIGSTOP) once the run is under way: (exit code, output, its nodes)."""
    bench = support.popen_bench(
        "run", "exp1", "--bus", "zenoh", "--out", str(out), "--quiet", "--peer-timeout-s", "2",
        "--no-rrd",
    )  # fmt: skip
    try:
        children = wait_under_way(bench, out)
        next(c for c in children if module in c.cmdline()).suspend()
        stdout, stderr = bench.communicate(timeout=120)
    finally:
        if bench.poll() is None:
            bench.kill()
            bench.communicate()
    return bench.returncode, stdout + stderr, children


@pytest.mark.slow
def test_a_controller_silent_beyond_the_peer_timeout_fails_the_run_naming_it(
    tmp_path: Path,
) -> None:
    code, output, children = _suspend_mid_run(tmp_path / "run", "controller")
    assert code == 1, output  # the DUT stopped answering: its fault
    s = summary(tmp_path / "run")
    assert any(
        "the controller stopped answering at step" in r and "2 s (--peer-timeout-s)" in r
        for r in s["reasons"]
    ), s["reasons"]
    assert s["safety"]["safe_stop"]  # the bench ran on: the rig's interlock tripped
    _, alive = psutil.wait_procs(children, timeout=10)  # the stopped one was killed too
    assert alive == []


@pytest.mark.slow
def test_a_rig_that_answers_nothing_beyond_the_peer_timeout_is_an_error_naming_it(
    tmp_path: Path,
) -> None:
    code, output, _ = _suspend_mid_run(tmp_path / "run", "rig_emulator")
    assert code == 3, output
    reasons = summary(tmp_path / "run")["reasons"]
    assert len(reasons) == 1 and "within 2 s (--peer-timeout-s) from: rig" in reasons[0], reasons


@pytest.mark.slow
def test_a_full_disk_is_an_error_and_the_summary_still_says_so(tmp_path: Path) -> None:
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a small tmpfs needs root")
    disk = tmp_path / "disk"
    disk.mkdir()
    mounted = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=768k", "tmpfs", str(disk)],
        capture_output=True,
        text=True,
    )
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {mounted.stderr.strip()}")
    try:
        proc = support.bench("run", "sim3", "--out", str(disk / "run"), "--quiet")
        assert proc.returncode == 3, proc.stdout + proc.stderr
        assert "Traceback" not in proc.stderr
        s = summary(disk / "run")
        assert s["outcome"] == "error"
        assert any("No space left on device" in r for r in s["reasons"]), s["reasons"]
        assert log_reads(disk / "run") > 100
    finally:
        subprocess.run(["umount", str(disk)], check=True)


@pytest.mark.slow
def test_a_second_bench_on_the_channel_refuses_and_the_first_run_passes(tmp_path: Path) -> None:
    channel = f"zenoh:dup_{uuid.uuid4().hex[:8]}"
    first = support.popen_bench(
        "run",
        "exp1",
        "--bus",
        channel,
        "--controller",
        "lugre-tuned",
        "--out",
        str(tmp_path / "first"),
        "--quiet",
        "--no-rrd",
    )
    try:
        wait_under_way(first, tmp_path / "first", size=5_000)
        second = support.bench(
            "run",
            "exp1",
            "--bus",
            channel,
            "--out",
            str(tmp_path / "second"),
            "--quiet",
            "--no-rrd",
        )
        stdout, stderr = first.communicate(timeout=300)
    finally:
        if first.poll() is None:
            first.kill()
    assert second.returncode == 3, second.stdout + second.stderr
    assert "another run is on the bus" in second.stderr and channel.split(":")[1] in second.stderr
    assert first.returncode == 0, stdout + stderr
    assert summary(tmp_path / "first")["outcome"] == "pass"


def test_out_holding_a_run_is_refused_unless_overwrite(forks: CommandForks, tmp_path: Path) -> None:
    out = tmp_path / "run"
    out.mkdir()
    (out / "summary.json").write_text("{}")
    proc = forks.bench("run", "exp1", "--out", str(out), "--quiet", "--no-rrd")
    assert (
        proc.returncode == 2 and "holds another run" in proc.stderr and "--overwrite" in proc.stderr
    ), proc.stderr
    assert (out / "summary.json").read_text() == "{}"
    (tmp_path / "file").write_text("x")
    proc = forks.bench("run", "exp1", "--out", str(tmp_path / "file"))
    assert proc.returncode == 2 and "is a file" in proc.stderr and "Traceback" not in proc.stderr


def test_a_bad_input_found_only_by_a_node_is_a_config_error(
    forks: CommandForks, tmp_path: Path
) -> None:
    proc = forks.bench(
        "run",
        "exp1",
        "--controller",
        "no_such_module_xyz:Law",
        "--out",
        str(tmp_path / "run"),
        "--quiet",
        "--no-rrd",
        timeout_s=120,
    )
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr  # checked before any node starts
    assert "no_such_module_xyz" in lines[0] and "Traceback" not in proc.stderr
    assert not (tmp_path / "run" / "summary.json").exists()  # no run took place


def test_a_bad_bus_option_is_one_line_and_a_config_error_summary(
    forks: CommandForks, tmp_path: Path
) -> None:
    """Found when the bus opens, after the run folder was made: the folder keeps the summary,
    and stderr says why in one line (no report is attempted for a run that never started)."""
    bus = f"zenoh:opt_{uuid.uuid4().hex[:8]}?rx_queue_size=0"
    proc = forks.bench("run", "exp1", "--bus", bus, "--out", str(tmp_path / "run"), "--quiet")
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert "rx_queue_size=0" in lines[0] and "an integer 1..10000000" in lines[0], lines
    assert summary(tmp_path / "run")["outcome"] == "config-error"
    assert not (tmp_path / "run" / "report.html").exists()


def test_a_silent_peer_at_start_up_is_an_error_naming_it(tmp_path: Path) -> None:
    proc = support.bench(
        "run",
        "exp1",
        "--bus",
        f"zenoh:silent_{uuid.uuid4().hex[:8]}",
        "--controller",
        "external",
        "--startup-timeout-s",
        "30",
        "--out",
        str(tmp_path / "run"),
        "--quiet",
        "--no-rrd",
        timeout_s=120,
    )
    assert proc.returncode == 3, proc.stdout + proc.stderr
    reasons = summary(tmp_path / "run")["reasons"]
    assert reasons == [
        "start-up: still missing a heartbeat of the controller after 30 s (--startup-timeout-s)"
    ]


@pytest.mark.slow
def test_an_external_rig_away_from_the_start_position_is_refused_before_step_0(
    tmp_path: Path,
) -> None:
    channel = f"ext_{uuid.uuid4().hex[:8]}"
    bench = support.popen_bench(
        "run",
        "exp1",
        "--rig",
        "external",
        "--bus",
        f"zenoh:{channel}",
        "--startup-timeout-s",
        "15",
        "--out",
        str(tmp_path / "run"),
        "--quiet",
        "--no-rrd",
    )
    rig = None
    try:
        deadline = time.monotonic() + 60  # liveness only: until the run's mesh is published
        while mesh_mod.load(channel) is None:
            assert time.monotonic() < deadline and bench.poll() is None, bench.communicate()
            time.sleep(0.02)
        rig = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "rig_emulator",
                "--rig",
                "lab",
                "--bus",
                f"zenoh:{channel}",
                "--start-position-mm",
                "150",
            ],
            env=support.env(),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            stdin=subprocess.DEVNULL,
        )
        stdout, stderr = bench.communicate(timeout=120)
    finally:
        for proc in (bench, rig):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()
    assert bench.returncode == 3, stdout + stderr
    reason = summary(tmp_path / "run")["reasons"][0]
    assert "it is at 150.000 mm, the scenario starts at 199.500 mm" in reason, reason
    assert log_reads(tmp_path / "run") > 0
    commands = [f["SyncCommand"] for f in decoded(tmp_path / "run", "BenchSync")]
    assert commands and set(commands) == {"Stop"}  # step 0 never went out


def _wait_for(path: Path, proc: subprocess.Popen[str]) -> None:
    """Until ``path`` exists (liveness bound only; the process must not have ended)."""
    deadline = time.monotonic() + 120
    while not path.exists():
        assert time.monotonic() < deadline and proc.poll() is None, proc.communicate()
        time.sleep(0.01)


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
@pytest.mark.parametrize("moment", ["folder made", "inputs written", "under way"])
def test_a_stop_signal_at_any_moment_is_an_error_outcome(
    tmp_path: Path, sig: signal.Signals, moment: str
) -> None:
    """Started as a script's background job (SIGINT ignored), stopped at three moments: the run
    folder just made, its inputs written (before any node), the step loop under way."""
    out = tmp_path / "run"
    bench = support.popen_bench(
        "run", "exp1", "--bus", f"zenoh:sig_{uuid.uuid4().hex[:8]}", "--out", str(out),
        "--quiet", "--no-rrd", sigint_ignored=True,
    )  # fmt: skip
    try:
        if moment == "under way":
            wait_under_way(bench, out, size=5_000)
        else:
            _wait_for(out / (".lock" if moment == "folder made" else "rig.toml"), bench)
        bench.send_signal(sig)
        _, stderr = bench.communicate(timeout=120)
    finally:
        if bench.poll() is None:
            bench.kill()
            bench.communicate()
    assert bench.returncode == 3 and "Traceback" not in stderr, stderr
    s = summary(out)
    assert s["outcome"] == "error" and any(sig.name in r for r in s["reasons"]), s["reasons"]


@pytest.mark.slow
def test_a_live_run_holds_its_folder_and_a_killed_one_shows_as_died(
    forks: CommandForks, tmp_path: Path
) -> None:
    out = tmp_path / "run"
    bench, children = support.realtime_run_under_way(out)
    try:
        before = (out / "scenario.toml").read_text()
        refused = forks.bench("run", "sim3", "--out", str(out), "--overwrite", "--no-rrd")
        assert refused.returncode == 2, refused.stderr
        lines = [line for line in refused.stderr.splitlines() if line.strip()]
        assert len(lines) == 1 and "a run is still running in it" in lines[0], lines
        assert f"pid {bench.pid}" in lines[0]
        assert (out / "scenario.toml").read_text() == before  # nothing of it was touched
        listed = forks.bench("runs", str(tmp_path))
        assert " running " in listed.stdout, listed.stdout
        bench.kill()  # SIGKILL: no clean-up of any kind
        bench.communicate()
    finally:
        if bench.poll() is None:
            bench.kill()
            bench.communicate()
        psutil.wait_procs(children, timeout=30)
    assert summary(out)["outcome"] == "running"  # what the dead run left
    listed = forks.bench("runs", str(tmp_path))
    assert " died " in listed.stdout and " running " not in listed.stdout, listed.stdout
    assert log_reads(out) > 100
    verify = subprocess.run(  # the recording has no footer (never closed), its data loads
        ["rerun", "rrd", "verify", "--check-footers", "false", str(out / "run.rrd")],
        capture_output=True, text=True, env=support.env(), timeout=120, check=False,
    )  # fmt: skip
    assert verify.returncode == 0, verify.stderr
    again = forks.bench("run", "exp1", "--out", str(out), "--overwrite", "--no-rrd", "--quiet")
    assert again.returncode == 0, again.stderr  # a dead run does not hold its folder


def _tmpfs(path: Path, size: str) -> None:
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a small tmpfs needs root")
    path.mkdir()
    mounted = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
        capture_output=True,
        text=True,
    )
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {mounted.stderr.strip()}")


def _fill(disk: Path, leave_kib: int) -> None:
    """Fill ``disk`` up to ``leave_kib`` KiB free."""
    free = shutil.disk_usage(disk).free - leave_kib * 1024
    with open(disk / "filler", "wb") as f:
        while free > 0:
            try:
                free -= f.write(b"\0" * min(free, 1 << 20))
                f.flush()
            except OSError:
                break


@pytest.mark.slow
@pytest.mark.parametrize("leave_kib", [0, 64])
def test_a_disk_full_before_the_start_is_an_error_without_a_traceback(
    tmp_path: Path, leave_kib: int
) -> None:
    """Full to the last block: nothing can be written, the one line says why; 64 KiB left: the
    summary says so too."""
    disk = tmp_path / "disk"
    _tmpfs(disk, "1m")
    try:
        _fill(disk, leave_kib)
        proc = support.bench("run", "exp1", "--out", str(disk / "run"), "--quiet", "--no-rrd")
        assert proc.returncode == 3, proc.stdout + proc.stderr
        assert "Traceback" not in proc.stderr
        bench_lines = [line for line in proc.stderr.splitlines() if line.startswith("bench")]
        assert bench_lines == [
            "bench: error: the bench cannot write the run: [Errno 28] No space left on device"
        ], proc.stderr
        if leave_kib:
            s = summary(disk / "run")
            assert s["outcome"] == "error" and len(s["reasons"]) == 1, s
            assert "No space left on device" in s["reasons"][0]
        else:  # no half-written summary that says nothing
            assert not (disk / "run" / "summary.json").exists()
    finally:
        subprocess.run(["umount", str(disk)], check=True)


@pytest.mark.slow
def test_a_second_bench_on_a_shared_endpoint_is_refused_and_the_first_goes_on(
    tmp_path: Path,
) -> None:
    port = mesh_mod.free_loopback_endpoint().rsplit(":", 1)[1]
    bus = f"zenoh:shared_{uuid.uuid4().hex[:8]}?connect=tcp/127.0.0.1:{port}"
    first = support.popen_bench(  # realtime: a minute on the bus, whatever the machine's load
        "run", "exp1", "--bus", bus, "--controller", "lugre-tuned", "--mode", "realtime",
        "--out", str(tmp_path / "first"), "--quiet", "--no-rrd",
        *(("--rt",) if realtime.missing_privilege() is None else ()),  # a loaded machine: --rt
    )  # fmt: skip
    try:
        wait_under_way(first, tmp_path / "first", size=5_000)
        second = support.bench(
            "run", "exp1", "--bus", bus, "--out", str(tmp_path / "second"), "--quiet", "--no-rrd"
        )
        stdout, stderr = first.communicate(timeout=300)
    finally:
        if first.poll() is None:
            first.kill()
            first.communicate()
    assert second.returncode == 3, second.stdout + second.stderr
    assert "another bench is running on the bus" in second.stderr
    assert first.returncode == 0, stdout + stderr
    assert summary(tmp_path / "first")["outcome"] == "pass"  # not ended by the second's Stop
