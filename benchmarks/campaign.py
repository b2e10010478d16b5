"""Campaign throughput: the whole ``bench campaign`` command against ``xargs -P2`` of ``bench run``.

    python benchmarks/campaign.py [--repeat 3] [--workers 2]

Method (every figure beside a baseline measured in this same run, rounds interleaved, medians):
- the cells: ``examples/campaigns/paper-matrix.toml``, 16 cells (exp1 and exp2 x lugre and
  pid x two seeds x the nominal plant and half its viscous friction), lockstep on ``virtual``,
  ``rrd = "failed"``;
- the engine: the whole command, ``python -m bench campaign FILE --out DIR --workers N --quiet``,
  wall time from its start to its exit (cluster start and stop, every cell, the evidence of the
  failed cells, results.parquet/csv, junit.xml, report.html), with 2 workers and with 1;
- the baseline: the same 16 cells as 16 ``bench run SCENARIO --controller C --seed S --no-rrd
  --no-report --quiet`` commands (each cell's resolved scenario in a file, the plant's factors in
  its ``[rig.perturb]``) run by ``xargs -P2``: no recording and no report, so the baseline does
  less than the campaign;
- a single run: ``bench run exp1 --bus virtual --no-report --no-rrd --quiet``, wall time of the
  process, and the same with the recording (``--no-report`` only).
The machine may be shared: the load average is printed at the start and the end.
"""

from __future__ import annotations

import argparse
import os
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
EXAMPLE = ROOT / "examples" / "campaigns" / "paper-matrix.toml"
TARGETS = {"cells_per_min": 150.0, "vs_xargs": 3.0, "two_vs_one": 1.8, "run_s": 1.0}


def _env() -> dict[str, str]:
    environ = dict(os.environ, CI="1")
    environ["PYTHONPATH"] = os.pathsep.join(
        [str(ROOT), *([environ["PYTHONPATH"]] if environ.get("PYTHONPATH") else [])]
    )
    return environ


def _wall(cmd: list[str] | str, *, shell: bool = False) -> float:
    started = time.perf_counter()
    done = subprocess.run(
        cmd,
        shell=shell,
        env=_env(),
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        check=False,
    )
    wall = time.perf_counter() - started
    if done.returncode not in (0, 1):
        raise SystemExit(f"{cmd if isinstance(cmd, str) else shlex.join(cmd)}: {done.stderr}")
    return wall


def _xargs_commands(folder: Path) -> Path:
    """One ``bench run`` line per cell of the example campaign, for ``xargs -P2``."""
    from bench.campaign.cells import expand
    from bench.campaign.file import load_campaign

    lines = []
    for i, cell in enumerate(expand(load_campaign(EXAMPLE))):
        scenario = folder / f"cell{i:02d}.toml"
        scenario.write_text(cell.scenario.to_toml())
        args = [sys.executable, "-m", "bench", "run", str(scenario), "--controller"]
        args += [cell.controller, "--seed", str(cell.seed), "--no-rrd", "--no-report", "--quiet"]
        args += ["--out", str(folder / "xargs" / f"cell{i:02d}"), "--overwrite"]
        lines.append(shlex.join(args))
    path = folder / "commands.txt"
    path.write_text("\n".join(lines) + "\n")
    return path


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="interleaved rounds (median)")
    parser.add_argument("--workers", type=int, default=2, help="workers of the fast engine run")
    args = parser.parse_args()
    cells = 16
    print(
        f"{cells} cells of {EXAMPLE.relative_to(ROOT)}; {os.cpu_count()} cores, "
        f"load average {os.getloadavg()[0]:.1f} at start"
    )
    walls: dict[str, list[float]] = {k: [] for k in ("many", "one", "xargs", "run", "run_rrd")}
    with tempfile.TemporaryDirectory(prefix="bench-campaign-") as tmp:
        folder = Path(tmp)
        commands = _xargs_commands(folder)
        bench = [sys.executable, "-m", "bench"]
        for r in range(args.repeat):  # interleaved: a change of the machine's load hits all
            for key, workers in (("many", args.workers), ("one", 1)):
                out = folder / f"campaign-{key}-{r}"
                walls[key].append(
                    _wall(
                        [
                            *(*bench, "campaign", str(EXAMPLE), "--out", str(out)),
                            *("--workers", str(workers), "--quiet"),
                        ]
                    )
                )
            walls["xargs"].append(
                _wall(
                    f"xargs -P2 -d '\\n' -I{{}} sh -c {{}} < {shlex.quote(str(commands))}",
                    shell=True,
                )
            )
            for key, extra in (("run", ["--no-rrd"]), ("run_rrd", [])):
                out = folder / f"run-{key}-{r}"
                walls[key].append(
                    _wall(
                        [
                            *(*bench, "run", "exp1", "--bus", "virtual", "--no-report"),
                            *("--quiet", *extra, "--out", str(out)),
                        ]
                    )
                )
    print(f"load average {os.getloadavg()[0]:.1f} at the end")
    med = {key: statistics.median(values) for key, values in walls.items()}

    def per_min(seconds: float) -> float:
        return 60.0 * cells / seconds

    rounds = ", ".join(f"{k} {[round(v, 2) for v in vs]}" for k, vs in walls.items())
    print(f"\nmedian of {args.repeat} interleaved rounds; every round, s: {rounds}\n")
    print("| case | wall s | cells/min |")
    print("|---|---|---|")
    print(
        f"| xargs -P2 of bench run (baseline) | {med['xargs']:.1f} | {per_min(med['xargs']):.0f} |"
    )
    print(
        f"| bench campaign, {args.workers} workers, whole command | {med['many']:.1f} | "
        f"{per_min(med['many']):.0f} |"
    )
    print(
        f"| bench campaign, 1 worker, whole command | {med['one']:.1f} | "
        f"{per_min(med['one']):.0f} |"
    )
    vs_xargs, two_vs_one = med["xargs"] / med["many"], med["one"] / med["many"]
    print()
    checks = [
        (f"campaign, {args.workers} workers", f"{per_min(med['many']):.0f} cells/min",
         per_min(med["many"]) >= TARGETS["cells_per_min"], ">= 150"),
        ("campaign vs xargs -P2", f"{vs_xargs:.2f}x", vs_xargs >= TARGETS["vs_xargs"], ">= 3x"),
        (f"{args.workers} workers vs 1", f"{two_vs_one:.2f}x", two_vs_one >= TARGETS["two_vs_one"],
         ">= 1.8x"),
        ("bench run exp1 --no-rrd --no-report", f"{med['run']:.2f} s",
         med["run"] < TARGETS["run_s"], "< 1 s"),
    ]  # fmt: skip
    for what, value, met, target in checks:
        print(f"- {what}: {value} (target {target}: {'met' if met else 'NOT met'})")
    print(
        f"- bench run exp1 with the recording: {med['run_rrd']:.2f} s "
        f"(+{med['run_rrd'] - med['run']:.2f} s for rerun's import and the file)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
