"""`bench fmu export` and `bench run --controller fmu:PATH.fmu`: the exported `lugre-tuned` runs
exp1 as the native law does (the same verdict, metrics and ThrustCmd stream; on `virtual` the
very same can.log), and a PI law compiled from C here runs it too. Real runs, real processes."""

from __future__ import annotations

import json
import uuid
import zipfile
from pathlib import Path

import can
import fmpy
import numpy as np
import pytest

from bench.record.export import load_series
from protocol import codec
from tests import support
from tests.fmi import c_fmu

pytestmark = pytest.mark.xdist_group("fmu-export")
DB = codec.load()
THRUST_CMD = DB.message("ThrustCmd").frame_id
SENDERS = {m.frame_id: (m.senders or ["Bench"])[0] for m in DB.db.messages}
#: the frames a node sends on its own clock, before the run's first step too (liveness)
UNSTEPPED = {m.frame_id for m in DB.db.messages if m.name.startswith(("Heartbeat_", "Status_"))}


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("fmu-runs")


@pytest.fixture(scope="module")
def law_fmu(folder: Path) -> Path:
    out = folder / "lugre-tuned.fmu"
    proc = support.bench("fmu", "export", "--controller", "lugre-tuned", "-o", str(out))
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines()[0].startswith(f"fmu: {out} (model ShieldLaw_lugre_tuned_")
    assert proc.stdout.splitlines()[-2:] == ["[fmu]", 'velocity = "finite-difference"']
    return out


def _run(out: Path, controller: str, bus: str = "virtual") -> Path:
    proc = support.bench("run", "exp1", "--controller", controller, "--bus", bus, "--out",
                         str(out), "--no-rrd", "--no-report")  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "outcome: pass" in proc.stdout
    return out


def _streams(run: Path, *, stepped: bool = False) -> dict[str, list[tuple[int, bytes]]]:
    """Each sender's frames in can.log, in order (id and payload): python-can's reader;
    ``stepped``: without the heartbeats and status frames."""
    out: dict[str, list[tuple[int, bytes]]] = {}
    with can.LogReader(str(run / "can.log")) as log:
        for msg in log:
            if stepped and msg.arbitration_id in UNSTEPPED:
                continue
            sender = SENDERS.get(msg.arbitration_id, "?")
            out.setdefault(sender, []).append((msg.arbitration_id, bytes(msg.data)))
    return out


def _thrust_cmds(run: Path) -> list[bytes]:
    return [data for frame_id, data in _streams(run)["Controller"] if frame_id == THRUST_CMD]


def _judged(run: Path) -> tuple[object, ...]:
    s = support.summary(run)
    return s["outcome"], s["reasons"], s["metrics"], s["steps"]


def test_the_exported_lugre_tuned_runs_exp1_as_the_native_law_on_virtual(
    law_fmu: Path, folder: Path
) -> None:
    native = _run(folder / "native-virtual", "lugre-tuned")
    fmu = _run(folder / "fmu-virtual", f"fmu:{law_fmu}")
    assert support.summary(fmu)["controller"] == f"fmu:{law_fmu}"
    assert _judged(fmu) == _judged(native)
    assert len(_thrust_cmds(fmu)) == 751
    assert _thrust_cmds(fmu) == _thrust_cmds(native)
    # one process, one clock: the whole bus is the same, frame for frame, stamp for stamp
    assert (fmu / "can.log").read_bytes() == (native / "can.log").read_bytes()


@pytest.mark.slow
def test_the_exported_lugre_tuned_runs_exp1_as_the_native_law_on_zenoh(
    law_fmu: Path, folder: Path
) -> None:
    channel = f"zenoh:fmu_{uuid.uuid4().hex[:8]}"
    native = _run(folder / "native-zenoh", "lugre-tuned", f"{channel}_n")
    fmu = _run(folder / "fmu-zenoh", f"fmu:{law_fmu}", f"{channel}_f")
    assert (
        support.summary(fmu)["processes"]["controller"]["pid"]
        != support.summary(native)["processes"]["controller"]["pid"]
    )
    assert _judged(fmu) == _judged(native)
    assert len(_thrust_cmds(fmu)) == 751
    ours, theirs = _streams(fmu, stepped=True), _streams(native, stepped=True)
    assert ours.keys() == theirs.keys() == {"Bench", "Rig", "Controller"}
    # three processes interleave differently, and a node's heartbeats follow the wall clock
    # until the first step; every sender's stepped frames are the same, payload for payload
    for sender in ours:
        assert ours[sender] == theirs[sender], sender


def test_a_pi_law_compiled_from_c_runs_exp1_through_bench_run(folder: Path) -> None:
    library = c_fmu.build_library(folder)
    pi = c_fmu.pi_fmu(folder / "pi.fmu", library)
    run = _run(folder / "pi-virtual", f"fmu:{pi}")
    assert len(_thrust_cmds(run)) == 751
    series = load_series(run)
    assert abs(series["error_mm"][-1]) < 0.01  # it holds the reference at the end
    # the FMU's own optional output reached the bus: its load estimate in ControllerDiag
    load = series["dut_load_estimate_kN"]
    assert np.isfinite(load).all() and np.ptp(load) > 1.0
    resolved = json.loads((run / "controller_resolved.json").read_text())
    assert (resolved["class"], resolved["fmu"]["model_name"]) == ("fmu", "pi_law")


def test_the_rig_exports_as_a_co_simulation_fmu(folder: Path) -> None:
    out = folder / "rig.fmu"
    proc = support.bench("fmu", "export", "--rig", "lab-hydraulic", "-o", str(out))
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith(f"fmu: {out} (model ShieldRig_lab_hydraulic_")
    md = fmpy.read_model_description(str(out))
    assert md.fmiVersion == "2.0" and md.coSimulation is not None
    causality = {v.name: v.causality for v in md.modelVariables}
    assert causality["thrust_pressure_setpoint_Pa"] == causality["load_force_N"] == "input"
    assert causality["encoder_count"] == causality["thrust_pressure_Pa"] == "output"
    with zipfile.ZipFile(out) as fmu:
        assert "resources/rig_emulator/rigs/lab-hydraulic.toml" in fmu.namelist()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--rig", "lab", "--gains", "g.toml"], "--gains: only with --controller, not with --rig"),
        (["--rig", "lab", "--datasheet", "lab"], "--datasheet: only with --controller"),
        (["--rig", "lab", "--controller", "pid"], "argument --controller: not allowed with"),
        (["--controller", "nosuch"], "--law 'nosuch': expected one of lugre, "),
        (["--controller", "fmu:law.fmu"], "--controller 'fmu:law.fmu': is an FMU already"),
        (["--rig", "nosuch"], "rig: 'nosuch' is neither a shipped rig"),
        (["--controller", "pid", "--datasheet", "nosuch"], "nosuch"),
    ],
)
def test_a_bad_export_is_one_line_and_exit_2(folder: Path, args: list[str], message: str) -> None:
    proc = support.bench("fmu", "export", *args, "-o", str(folder / "bad.fmu"))
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert proc.stderr.startswith("bench: error: ") and proc.stderr.count("\n") == 1
    assert message in proc.stderr
    assert not (folder / "bad.fmu").exists()


def test_an_fmu_path_that_is_no_fmu_is_refused_before_anything_runs(folder: Path) -> None:
    out = folder / "law.zip"
    proc = support.bench("fmu", "export", "--controller", "pid", "-o", str(out))
    assert (proc.returncode, proc.stderr) == (
        2,
        f"bench: error: -o '{out}': an FMU's file name ends in .fmu\n",
    )
    proc = support.bench("run", "exp1", "--controller", f"fmu:{folder / 'missing.fmu'}",
                         "--out", str(folder / "missing"), "--no-rrd")  # fmt: skip
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "missing.fmu" in proc.stderr
