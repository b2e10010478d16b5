"""Benchmark of the plant integrators: 60 s at 80 ms steps, ideal and compressible, beside Radau.

Runs ``tests/rig_emulator/reference.scenario_lab_60s`` (start from rest, sliding with per-step
command ripple, stick-slip, a load step, reversal, stop) on the ideal lab rig (the baseline) and
on ``lab-hydraulic`` (compressible oil, relief valves), and 60 s of the machine and of
``machine-hydraulic``, each with ``rig_emulator.plant.advance`` and with
``solve_ivp(method="Radau", rtol=1e-10)`` in the same process. Prints wall time, real-time
factor, substeps per step, the speed ratio to Radau, the maximum position error and the
compressible/ideal cost ratio. Targets: >= 1000x real time and <= 1 um on every rig, judged on
the process's CPU time (best of ``--repeat``): on a shared machine the wall time also counts the
waits for a core (both are printed, with the load average before and after).

The compressible rigs run three ways in the same process: "compiled" (``plant.advance`` as
shipped: the arrowhead kernel compiled by numba, ``rig_emulator.numerics.compiled_kernel``),
"interpreter" (the same kernel source in the interpreter: ``compressible.USE_COMPILED = False`` runs
``arrowhead.run``, the compiled kernel's ``py_func``) and "general" (the general 7x7 numpy
eigen-decomposition at every substep, 1 nm local tolerance, the integrator before the arrowhead
kernel; ``--no-general`` leaves it out). The kernel is compiled or loaded from numba's cache before
the timings, and the time that took is printed; the ideal rigs are the baseline of the same work
without the oil.

    python benchmarks/plant.py [--repeat N] [--no-radau] [--no-general]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rig_emulator import compressible, plant
from rig_emulator.numerics import compiled_kernel as jit
from rig_emulator.numerics import compressible_substep as arrowhead
from rig_emulator.params import RigParams, load_rig
from tests.rig_emulator.reference import (
    PERIOD_S,
    Command,
    machine_commands,
    run_plant,
    run_radau,
    scenario_lab_60s,
)

TARGET_RTF = 1000.0
TARGET_ERR_M = 1e-6


#: The compressible integrator as merged before the arrowhead kernel: the general 7x7 numpy
#: eigen-decomposition at every substep, local tolerance 1 nm (measured beside today's).
BEFORE_TOLERANCE_M = 1e-9
#: the compressible plant's variants: (label, arrowhead kernel, compiled, local tolerance)
VARIANTS = (
    ("general", False, False, BEFORE_TOLERANCE_M),
    ("interpreter", True, False, None),
    ("compiled", True, True, None),
)


@contextmanager
def _variant(use_arrowhead: bool, compiled: bool) -> Iterator[None]:
    """The compressible integrator with or without the arrowhead kernel, compiled or not."""
    saved = compressible.USE_ARROWHEAD, compressible.USE_COMPILED
    compressible.USE_ARROWHEAD, compressible.USE_COMPILED = use_arrowhead, compiled
    try:
        yield
    finally:
        compressible.USE_ARROWHEAD, compressible.USE_COMPILED = saved


def _count_substeps(
    p: RigParams, commands: list[Command], x0: float, tolerance_m: float | None
) -> int:
    """Substep attempts of one run (ideal; compressible: the kernel's and the general ones)."""
    calls = 0
    compiled = compressible.USE_COMPILED
    compressible.USE_COMPILED = False  # the interpreter's kernel: the same substeps, watchable
    if p.hydraulics.compressible:
        spied = [(compressible, "step"), (arrowhead, "stage")]
    else:
        spied = [(plant, "_step")]
    originals = [getattr(module, name) for module, name in spied]

    def counting(original: Callable[..., Any]) -> Callable[..., Any]:
        def count(*args: object) -> object:
            nonlocal calls
            calls += 1
            return original(*args)

        return count

    for (module, name), original in zip(spied, originals, strict=True):
        setattr(module, name, counting(original))
    try:
        run_plant(p, commands, PERIOD_S, x0, tolerance_m)
    finally:
        for (module, name), original in zip(spied, originals, strict=True):
            setattr(module, name, original)
        compressible.USE_COMPILED = compiled
    return calls


def _timed(
    label: str,
    p: RigParams,
    commands: list[Command],
    x0: float,
    repeat: int,
    ref: np.ndarray | None,
    tolerance_m: float | None = None,
) -> tuple[float, float | None]:
    """One variant's figures; returns (best CPU time s, max |x - x_Radau| m or None)."""
    duration = len(commands) * PERIOD_S
    walls = []
    cpus = []
    ours = None
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        ours = run_plant(p, commands, PERIOD_S, x0, tolerance_m)
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    t_ours, t_cpu = min(walls), min(cpus)
    assert ours is not None
    substeps = _count_substeps(p, commands, x0, tolerance_m)
    rtf, rtf_cpu = duration / t_ours, duration / t_cpu
    err = None if ref is None else float(np.max(np.abs(ours[:, 1] - ref[:, 1])))
    err_text = "" if err is None else f"  max |x - x_Radau| = {err * 1e9:.2f} nm"
    met = rtf_cpu >= TARGET_RTF and (err is None or err <= TARGET_ERR_M)
    print(
        f"  {label:<14}: {t_cpu * 1e3:6.1f} ms CPU, x{rtf_cpu:,.0f} real time; wall "
        f"{t_ours * 1e3:6.1f} ms, x{rtf:,.0f} (best of {repeat})  "
        f"{substeps / len(commands):.1f} substeps/step{err_text}  "
        f"target {'met' if met else 'NOT met'}"
    )
    return t_cpu, err


def bench(
    name: str,
    p: RigParams,
    commands: list[Command],
    x0: float,
    repeat: int,
    radau: bool,
    general: bool,
) -> dict[str, float]:
    """Prints the figures of one rig (compressible: each variant); returns CPU times by variant
    ("advance" for an ideal rig)."""
    duration = len(commands) * PERIOD_S
    print(f"{name} ({p.hydraulics.model}): {duration:.0f} s simulated, {len(commands)} steps")
    ref = None
    t_ref = 0.0
    if radau:
        c0 = time.process_time()
        ref = run_radau(p, commands, PERIOD_S, x0, rtol=1e-10)
        t_ref = time.process_time() - c0
    cpu: dict[str, float] = {}
    if p.hydraulics.compressible:
        for label, use_arrowhead, compiled, tolerance_m in VARIANTS:
            if label == "general" and not general:
                continue
            with _variant(use_arrowhead, compiled):
                cpu[label], _err = _timed(label, p, commands, x0, repeat, ref, tolerance_m)
        t_ours = cpu["compiled"]
        print(
            f"  compiled kernel / interpreter's (same run): "
            f"{cpu['interpreter'] / cpu['compiled']:.1f}x faster"
        )
    else:
        t_ours = cpu["advance"] = _timed("plant.advance", p, commands, x0, repeat, ref)[0]
    if radau:
        print(
            f"  Radau 1e-10   : {t_ref * 1e3:6.1f} ms CPU, x{duration / t_ref:,.1f} real time  "
            f"(advance is {t_ref / t_ours:,.0f}x faster)"
        )
    return cpu


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5, help="timed repetitions (best is kept)")
    parser.add_argument("--no-radau", action="store_true", help="skip the Radau references")
    parser.add_argument(
        "--no-general", action="store_true", help="skip the general (numpy) compressible path"
    )
    args = parser.parse_args(argv)
    radau, general = not args.no_radau, not args.no_general
    print("load average (1, 5, 15 min): {:.1f} {:.1f} {:.1f}".format(*os.getloadavg()))
    c0 = time.process_time()
    jit.warm_up()
    info = jit.info()
    assert info is not None
    print(
        f"compiled kernel: {'loaded from the cache' if info.loaded else 'compiled'} in "
        f"{info.seconds:.2f} s wall, {time.process_time() - c0:.2f} s CPU (numba import included; "
        f"cache {info.cache_dir or 'none'})"
    )
    cpu = {}
    for rig in ("lab", "lab-hydraulic"):
        p = load_rig(rig)
        commands = scenario_lab_60s(p, PERIOD_S)
        cpu[rig] = bench(rig, p, commands, 0.1995, args.repeat, radau, general)
    for rig in ("machine", "machine-hydraulic"):
        p = load_rig(rig)
        commands = machine_commands(p, 60.0, 11, 2.0, 30.0)
        cpu[rig] = bench(rig, p, commands, 0.1, args.repeat, radau, general)
    print(
        "compressible (compiled) / ideal CPU cost (same run): "
        f"lab x{cpu['lab-hydraulic']['compiled'] / cpu['lab']['advance']:.2f}, "
        f"machine x{cpu['machine-hydraulic']['compiled'] / cpu['machine']['advance']:.2f}"
    )
    print("load average (1, 5, 15 min): {:.1f} {:.1f} {:.1f}".format(*os.getloadavg()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
