"""The compiled kernel (``numerics.compiled_kernel``) against the interpreter's: cache, laziness.

The compiled ``arrowhead.run`` and its ``py_func`` (the same source in the interpreter) are run on
every kernel call of real runs of both hydraulic rigs and of an underdamped lab rig (complex
eigenvalues): they agree bit for bit (no fastmath; the same libm). The cache is exercised in fresh
processes: two compiling into one empty directory at once, a cached kernel failing the probe
(compiled again), a package directory that cannot hold a cache (numba's user directory instead),
no usable directory at all (compiled in memory).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rig_emulator import compressible
from rig_emulator.numerics import compiled_kernel as jit
from rig_emulator.numerics import compressible_substep as arrowhead
from rig_emulator.params import RigParams, load_rig
from tests.rig_emulator.reference import (
    PERIOD_S,
    Command,
    machine_commands,
    run_plant,
    scenario_lab_60s,
)

REPO = Path(__file__).resolve().parents[2]


def _case(rig: str) -> tuple[RigParams, list[Command], float]:
    if rig == "machine-hydraulic":
        p = load_rig(rig)
        return p, machine_commands(p, 60.0, 11, 2.0, 30.0), 0.1
    p = load_rig("lab-hydraulic")
    if rig == "underdamped":
        p = replace(p, sigma2_N_s_per_m=2e6)  # the oil column and the bristles ring
    return p, scenario_lab_60s(p, PERIOD_S), 0.1995


def _interpreted(p: RigParams, commands: list[Command], x0: float) -> tuple[Any, list[Any]]:
    """A run with the interpreter's kernel, and the arguments of every call of it."""
    calls: list[tuple[Any, ...]] = []
    run = arrowhead.run

    def spy(*args: Any) -> Any:
        calls.append(args)
        return run(*args)

    saved = compressible.USE_COMPILED
    compressible.USE_COMPILED = False
    arrowhead.run = spy
    try:
        result = run_plant(p, commands, PERIOD_S, x0)
    finally:
        arrowhead.run = run
        compressible.USE_COMPILED = saved
    return result, calls


def test_the_compiled_kernel_is_the_interpreters_source_compiled() -> None:
    compiled: Any = jit.kernel()
    assert compiled.py_func is arrowhead.run
    info = jit.info()
    assert info is not None and info.seconds > 0.0


@pytest.mark.parametrize("rig", ["lab-hydraulic", "machine-hydraulic", "underdamped"])
def test_compiled_and_interpreted_kernels_agree_bit_for_bit(rig: str) -> None:
    p, commands, x0 = _case(rig)
    interpreted, calls = _interpreted(p, commands, x0)
    compiled: Any = jit.kernel()
    substeps = oscillating = 0
    for args in calls:
        got = compiled(*args)
        assert got == compiled.py_func(*args), args  # state, time reached, next substep, count
        substeps += got[3]
    assert substeps > 500 and len(calls) >= len(commands)
    if rig == "underdamped":  # the complex arithmetic ran: an oscillatory pair in some substeps
        for args in calls:
            dec = arrowhead.decompose(args[0], args[1])
            oscillating += dec[0] and any(e[0].imag != 0.0 for e in dec[18])
        assert oscillating > 20
    # and the whole run (the kernel and the general substeps it hands back)
    assert compressible.USE_COMPILED
    np.testing.assert_array_equal(run_plant(p, commands, PERIOD_S, x0), interpreted)


_PROBE = """
import json, sys
from rig_emulator import compressible
from rig_emulator.numerics import compressible_substep as arrowhead
from rig_emulator.numerics import compiled_kernel as jit
from rig_emulator.params import load_rig

p = load_rig("lab-hydraulic")
k = compressible.Interval(p, 1, 12e6, 10e6, 10e6)
y = (0.2, 1e-3, 1e-5, 11e6, 10e6, 12e6, 10e6)
args = (k.consts, y, 0.0, 0.08, 1e-3, 1e-8, p.stroke_min_m, p.stroke_max_m, 1e-7)
if sys.argv[1:] == ["distrust"]:  # as if the cache held another kernel
    jit.trusted = lambda run: False
jit.warm_up()
info = jit.info()
got = jit.kernel()(*args)
print(json.dumps({"cache_dir": info.cache_dir, "loaded": info.loaded,
                  "compiled": got, "interpreted": arrowhead.run(*args)}))
"""


def _probe(env: dict[str, str], cwd: Path, *argv: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-c", _PROBE, *argv],
        cwd=cwd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _result(proc: subprocess.Popen[str]) -> dict[str, Any]:
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err
    result: dict[str, Any] = json.loads(out)
    assert result["compiled"] == result["interpreted"]
    assert result["compiled"][3] > 0  # substeps taken
    return result


def _env(tmp_path: Path, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    env["PYTHONPATH"] = str(REPO)
    env["XDG_CACHE_HOME"] = str(tmp_path / "user-cache")
    env.update(extra)
    return env


@pytest.mark.slow
def test_two_processes_compiling_into_one_cache_at_once(tmp_path: Path) -> None:
    env = _env(tmp_path, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    first, second = _probe(env, tmp_path), _probe(env, tmp_path)
    a, b = _result(first), _result(second)
    assert a["compiled"] == b["compiled"]
    assert a["cache_dir"].startswith(str(tmp_path / "cache"))
    third = _result(_probe(env, tmp_path))
    assert third["loaded"] and third["compiled"] == a["compiled"]
    # a cached kernel that fails the probe is compiled again, in memory
    fourth = _result(_probe(env, tmp_path, "distrust"))
    assert not fourth["loaded"] and fourth["cache_dir"] is None
    assert fourth["compiled"] == a["compiled"]


def test_a_kernel_is_trusted_only_if_it_gives_the_interpreters_result() -> None:
    assert jit.trusted(jit.kernel())

    def off_by_one_ulp(*args: Any) -> Any:
        y, s, hs, n = arrowhead.run(*args)
        return (np.nextafter(y[0], 1.0), *y[1:]), s, hs, n

    assert not jit.trusted(off_by_one_ulp)


def _package_copy(tmp_path: Path) -> Path:
    """The packages the kernel imports, copied; their ``__pycache__`` cannot be created (a file
    stands there: not writable, even for root)."""
    root = tmp_path / "site"
    for package in ("rig_emulator", "protocol"):
        shutil.copytree(
            REPO / package, root / package, ignore=shutil.ignore_patterns("__pycache__")
        )
        for init in (root / package).rglob("__init__.py"):  # the package and its sub-packages
            (init.parent / "__pycache__").write_text("")
    return root


@pytest.mark.slow
def test_a_package_directory_without_a_cache_uses_the_users(tmp_path: Path) -> None:
    root = _package_copy(tmp_path)
    env = _env(tmp_path, PYTHONPATH=str(root))
    result = _result(_probe(env, tmp_path))
    assert result["cache_dir"].startswith(str(tmp_path / "user-cache"))
    assert not result["loaded"]


@pytest.mark.slow
def test_no_usable_cache_directory_compiles_in_memory(tmp_path: Path) -> None:
    root = _package_copy(tmp_path)
    blocked = tmp_path / "a-file"
    blocked.write_text("")
    env = _env(
        tmp_path, PYTHONPATH=str(root), XDG_CACHE_HOME=str(blocked), NUMBA_CACHE_DIR=str(blocked)
    )
    result = _result(_probe(env, tmp_path))
    assert result["cache_dir"] is None and not result["loaded"]


_LAZY = """
import json, sys
import bench.cli, controller, protocol.codec
from rig_emulator import plant
from rig_emulator.params import load_rig

lab = load_rig("lab")
state = plant.initial_state(lab, 0.2)
state = plant.advance(lab, state, thrust_pressure_setpoint_Pa=5e6, load_force_N=1e4,
                      group_mask=1, dt_s=0.08)
ideal = "numba" in sys.modules
plant.initial_state(load_rig("lab-hydraulic"), 0.2)
from rig_emulator.numerics import compiled_kernel as jit
print(json.dumps({"ideal": ideal, "hydraulic": "numba" in sys.modules,
                  "built": jit.info() is not None}))
"""


def test_numba_is_imported_by_a_compressible_rig_only_and_at_start_up(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    env["PYTHONPATH"] = str(REPO)
    out = subprocess.run(
        [sys.executable, "-c", _LAZY],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
        check=True,
    )
    seen = json.loads(out.stdout)
    # the ideal rig, the bench and the controller: no numba; a hydraulic rig: built at start-up
    assert seen == {"ideal": False, "hydraulic": True, "built": True}
