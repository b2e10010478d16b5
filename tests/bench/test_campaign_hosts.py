"""A cluster of "other hosts" on 127.0.0.1: a TLS scheduler and two workers started from folders
of their own, in a venv that has the package only from a wheel this test builds (no checkout, no
shared folder with the client). The campaign ships what its cells read: a user's law module, a
controller datasheet and a rig file beside the campaign file.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import sysconfig
import textwrap
import time
from collections.abc import Iterator
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from bench.record.provenance import package_version
from tests.bench.campaign_support import bench
from tests.support import REPO, scenario_toml

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("campaign_hosts")]

LAW = '''\
"""A user's law that the workers do not have: constant thrust, a third of the rig's maximum."""
from controller.api import Command


class ThirdThrust:
    name = "third-thrust"

    def __init__(self, thrust_N):
        self.thrust_N = thrust_N

    @classmethod
    def from_config(cls, plant, gains):
        return cls(plant.thrust_max_N / 3.0)

    def initial_state(self, measurement, reference):
        return 0

    def step(self, state, measurement, reference):
        return state + 1, Command(self.thrust_N)
'''


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _certificates(folder: Path) -> dict[str, Path]:
    """A CA, and one certificate and key signed by it, as PEM files."""
    from distributed.security import Security

    sec = Security.temporary()
    files = {"ca": folder / "ca.pem", "cert": folder / "cert.pem", "key": folder / "key.pem"}
    files["ca"].write_text(sec.tls_ca_file)
    files["cert"].write_text(sec.tls_scheduler_cert)
    files["key"].write_text(sec.tls_scheduler_key)
    for path in files.values():
        path.chmod(0o600)
    return files


def _venv_with_wheel(tmp: Path) -> Path:
    """A venv whose only copy of the package is the wheel built here from the sources; its
    dependencies come from this interpreter's site-packages on PYTHONPATH (no index offline)."""
    src = tmp / "src"
    src.mkdir()
    for name in ("bench", "protocol", "controller", "rig_emulator"):
        shutil.copytree(REPO / name, src / name, ignore=shutil.ignore_patterns("__pycache__"))
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy(REPO / name, src / name)
    wheels = tmp / "wheels"
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
         str(src), "-w", str(wheels)],
        check=True, timeout=600, cwd=tmp, capture_output=True,
    )  # fmt: skip
    (wheel,) = wheels.glob("shield_hil-*.whl")
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)
    subprocess.run(
        [str(venv / "bin" / "python"), "-m", "pip", "install", "-q", "--no-deps", "--no-index",
         str(wheel)],
        check=True, timeout=300, capture_output=True,
    )  # fmt: skip
    return venv


def _dependencies(tmp: Path) -> Path:
    """A folder of this interpreter's installed packages without the project itself (links):
    the venv's workers see the dependencies, and the package and its metadata only from the
    wheel (a PYTHONPATH folder runs no .pth file, so no editable install is seen either)."""
    deps = tmp / "deps"
    deps.mkdir(exist_ok=True)
    for entry in Path(sysconfig.get_paths()["purelib"]).iterdir():
        if entry.name.lower().startswith(("shield_hil", "__editable__", "shield-hil")):
            continue
        if not (deps / entry.name).exists():
            (deps / entry.name).symlink_to(entry)
    return deps


def _worker_env(tmp: Path) -> dict[str, str]:
    """No checkout on the path, the dependencies only."""
    environ = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    environ["PYTHONPATH"] = str(_dependencies(tmp))
    environ["CI"] = "1"
    return environ


@contextlib.contextmanager
def _started(cmds: list[tuple[list[str], Path]], environ: dict[str, str]) -> Iterator[None]:
    procs = []
    try:
        for cmd, cwd in cmds:
            cwd.mkdir(parents=True, exist_ok=True)
            log = (cwd / "process.log").open("wb")
            procs.append(
                subprocess.Popen(cmd, cwd=cwd, env=environ, stdout=log, stderr=subprocess.STDOUT)
            )
            time.sleep(1.0)  # the scheduler listens before the workers dial it
        yield
    finally:
        for proc in reversed(procs):
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for proc in procs:
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def test_workers_in_another_venv_and_folders_run_cells_that_carry_their_files(
    tmp_path: Path,
) -> None:
    venv = _venv_with_wheel(tmp_path)
    python = str(venv / "bin" / "python")
    where = subprocess.run(
        [python, "-c", "import bench; from importlib import metadata as m\n"
         "print(bench.__file__, m.distribution('shield-hil')._path)"],
        capture_output=True, text=True, env=_worker_env(tmp_path), cwd=tmp_path, timeout=60,
        check=True,
    )  # fmt: skip
    code, meta = where.stdout.split()
    assert code.startswith(str(venv)) and meta.startswith(str(venv)), where.stdout  # the wheel
    tls = _certificates(tmp_path)
    flags = ["--tls-ca-file", str(tls["ca"]), "--tls-cert", str(tls["cert"])]
    flags += ["--tls-key", str(tls["key"])]
    port = _free_port()
    address = f"tls://127.0.0.1:{port}"
    dask = [python, "-m", "dask"]
    scheduler = [*dask, "scheduler", "--host", "127.0.0.1", "--port", str(port)]
    scheduler += ["--no-dashboard", "--protocol", "tls", *flags]
    workers = [
        (
            [
                *(*dask, "worker", address, "--nthreads", "1", "--no-dashboard"),
                *("--host", "127.0.0.1", "--local-directory", str(tmp_path / f"host{i}" / "w")),
                *flags,
            ],
            tmp_path / f"host{i}",
        )
        for i in (1, 2)
    ]
    # the campaign's own folder: a law module, a datasheet and a rig file the workers lack
    campaign_dir = tmp_path / "study"
    campaign_dir.mkdir()
    (campaign_dir / "studylaw.py").write_text(LAW)
    shutil.copy(REPO / "controller" / "configs" / "lab.toml", campaign_dir / "my-sheet.toml")
    shutil.copy(REPO / "rig_emulator" / "rigs" / "lab.toml", campaign_dir / "my-rig.toml")
    text = scenario_toml("mine").replace('rig = "lab"', 'rig = "my-rig.toml"')
    (campaign_dir / "mine.toml").write_text('controller_datasheet = "my-sheet.toml"\n' + text)
    path = campaign_dir / "study.toml"
    path.write_text(
        textwrap.dedent("""\
        name = "study"
        scenarios = ["mine.toml"]
        controllers = ["studylaw:ThirdThrust", "pid"]
        seeds = [1, 2]
        rrd = "none"
        cell_timeout_s = 300
        """)
    )
    out = tmp_path / "out"
    with _started([(scheduler, tmp_path / "scheduler"), *workers], _worker_env(tmp_path)):
        done = bench(
            "campaign", str(path), "--out", str(out), "--scheduler", address,
            "--workers", "2", "--worker-wait-s", "120", "--quiet", *flags,
            timeout_s=600,
        )  # fmt: skip
    assert done.returncode in (0, 1), done.stdout + done.stderr
    rows = {r["cell"]: r for r in pq.read_table(out / "results.parquet").to_pylist()}
    assert len(rows) == 4
    assert {r["outcome"] for r in rows.values()} <= {"pass", "fail"}, rows
    # the cells ran on the workers started elsewhere; which of the two took how many is
    # Dask's scheduling (the wall clock), not a result
    ran_on = {r["worker"] for r in rows.values()}
    assert 1 <= len(ran_on) <= 2 and all(w.startswith("tls://127.0.0.1:") for w in ran_on)
    assert {r["version"] for r in rows.values()} == {package_version()}
    for cell, row in rows.items():
        summary = json.loads((out / "runs" / cell / "summary.json").read_text())
        assert summary["folder"] == str((out / "runs" / cell).resolve())
        assert summary["campaign"]["worker_folder"].startswith(str(tmp_path / "host"))
        assert summary["dbc_sha256"] == row["dbc_sha256"]
        sheet = (out / "runs" / cell / "controller.toml").read_text()
        assert sheet == (campaign_dir / "my-sheet.toml").read_text()
    law = rows["mine__studylaw_ThirdThrust__nominal__seed1"]
    assert law["peak_thrust_kN"] is not None
    # and a worker of another version is refused before the first cell, in one line
    metadata = next((venv / "lib").glob("python*/site-packages/shield_hil-*.dist-info/METADATA"))
    metadata.write_text(
        metadata.read_text().replace(f"Version: {package_version()}", "Version: 0.0.1")
    )
    port = _free_port()
    address = f"tls://127.0.0.1:{port}"
    scheduler[scheduler.index("--port") + 1] = str(port)
    workers = [([*cmd[:2], cmd[2], "worker", address, *cmd[5:]], cwd) for cmd, cwd in workers[:1]]
    with _started([(scheduler, tmp_path / "scheduler2"), *workers], _worker_env(tmp_path)):
        refused = bench(
            "campaign", str(path), "--out", str(tmp_path / "out2"), "--scheduler", address,
            "--worker-wait-s", "120", "--quiet", *flags, timeout_s=300,
        )  # fmt: skip
    assert refused.returncode == 2, refused.stdout + refused.stderr
    (line,) = refused.stderr.strip().splitlines()
    assert line.startswith("bench: error: the Dask worker tls://127.0.0.1:")
    assert line.endswith(
        f"has shield-hil 0.0.1, this client {package_version()}: install the client's "
        "version on every worker"
    )
