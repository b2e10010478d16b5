"""Campaign throughput: the whole ``bench campaign`` command against ``xargs -P2`` of ``bench run``.

    python benchmarks/campaign.py [--repeat 3] [--workers 2]
    python benchmarks/campaign.py --monte-carlo 1000 [--workers 2]

Method (every figure beside a baseline measured in this same run, rounds interleaved, medians):
- the cells: ``examples/campaigns/paper-matrix.toml``, 16 cells (exp1 and exp2 x lugre and
  pid x two seeds x the nominal plant and half its viscous friction), lockstep on ``virtual``,
  ``rrd = "failed"``;
- the engine: the whole command, ``python -m bench campaign FILE --out DIR --workers N --quiet``,
  wall time from its start to its exit (cluster start and stop, every cell, the evidence of the
  failed cells, results.parquet/csv, junit.xml, report.html), with 2 workers and with 1; the
  phases the campaign itself records in ``campaign.json`` (seconds since its process started)
  and its CPU time (client process; cells in their hosts);
- the baseline: the same 16 cells as 16 ``bench run SCENARIO --controller C --seed S --no-rrd
  --no-report --quiet`` commands (each cell's resolved scenario in a file, the plant's factors in
  its ``[rig.perturb]``) run by ``xargs -P2``: no recording and no report, so the baseline does
  less than the campaign;
- a single run: ``bench run exp1 --bus virtual --no-report --no-rrd --quiet``, wall and CPU time
  of the process, the same with the recording (``--no-report`` only), ``python -c "import
  rerun"`` (what the recording costs at least) and ``python -c pass`` (the interpreter's start).
- every process runs with its bytecode cached (as an installed package has it, whatever
  ``PYTHONDONTWRITEBYTECODE`` says) in ``PYTHONPYCACHEPREFIX`` or a folder of this benchmark,
  filled by one untimed round first (``--no-warm-up``: none, the cache is filled already).

``--monte-carlo N``: one campaign of N lab cells (exp1, 60 s simulated, lugre) whose plant is
drawn per cell (``draws = N``: mass and three friction values each within a range around the lab
rig), ``rrd = "failed"``, the whole command with its report, with ``--workers``; the resident
memory (psutil) of the client, of the fork server of its workers, and of every worker and
cell host sampled every 0.5 s: at its start, once warm (a tenth of the cells done, at most 50),
at a quarter, half, three quarters and all of the cells, its peak, and the growth from warm to
three quarters; wall time and cells/min.

The machine may be shared: the load average is printed at the start and the end. Exit 1 when a
target is not met.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import resource
import shlex
import shutil
import statistics
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
EXAMPLE = ROOT / "examples" / "campaigns" / "paper-matrix.toml"
TARGETS = {"cells_per_min": 150.0, "vs_xargs": 3.0, "two_vs_one": 1.8, "run_s": 1.0}
MC_TARGET_S = 600.0  # a Monte-Carlo campaign of 1000 cells, report included
SAMPLE_S = 0.5
MIB = 2**20


def _env(pycache: Path) -> dict[str, str]:
    """CI=1, this tree first on PYTHONPATH, the bytecode cached in ``PYTHONPYCACHEPREFIX`` when
    it is set, else in ``pycache``."""
    environ = dict(os.environ, CI="1")
    environ.setdefault("PYTHONPYCACHEPREFIX", str(pycache))
    environ.pop("PYTHONDONTWRITEBYTECODE", None)
    environ["PYTHONPATH"] = os.pathsep.join(
        [str(ROOT), *([environ["PYTHONPATH"]] if environ.get("PYTHONPATH") else [])]
    )
    return environ


def _children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


class _TreeCpu:
    """CPU time of every process under ``pid`` (sampled every 0.1 s, the last sample of each
    process kept: a process that a campaign leaves to exit on its own is waited for by nobody,
    so the kernel's count of waited-for children misses it)."""

    def __init__(self, pid: int) -> None:
        import psutil

        self.root = psutil.Process(pid)
        self.seen: dict[int, float] = {}
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        import psutil

        while not self.stop.wait(0.1):
            try:
                procs = [self.root, *self.root.children(recursive=True)]
            except psutil.Error:
                continue
            for proc in procs:
                try:
                    times = proc.cpu_times()
                except psutil.Error:
                    continue
                self.seen[proc.pid] = times.user + times.system

    def total_s(self) -> float:
        self.stop.set()
        self.thread.join()
        return sum(self.seen.values())


def _timed(
    cmd: list[str] | str, environ: dict[str, str], *, shell: bool = False
) -> tuple[float, float]:
    """Wall and CPU time of ``cmd``: the CPU of every process it started, the larger of the
    kernel's count of waited-for children and a sample of its process tree."""
    cpu0, started = _children_cpu_s(), time.perf_counter()
    proc = subprocess.Popen(
        cmd,
        shell=shell,
        env=environ,
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    tree = _TreeCpu(proc.pid)
    _, stderr = proc.communicate()
    wall = time.perf_counter() - started
    cpu = max(_children_cpu_s() - cpu0, tree.total_s())
    if proc.returncode not in (0, 1):
        raise SystemExit(f"{cmd if isinstance(cmd, str) else shlex.join(cmd)}: {stderr}")
    return wall, cpu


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


def _cases(folder: Path, workers: int, commands: Path, r: int) -> dict[str, list[str] | str]:
    """One round: every case's command line (wall time and CPU of each measured by the caller)."""
    bench = [sys.executable, "-m", "bench"]
    run = [*bench, "run", "exp1", "--bus", "virtual", "--no-report", "--quiet"]
    campaign = [*bench, "campaign", str(EXAMPLE), "--quiet", "--out"]
    return {
        "many": [*campaign, str(folder / f"many-{r}"), "--workers", str(workers)],
        "one": [*campaign, str(folder / f"one-{r}"), "--workers", "1"],
        "xargs": f"xargs -P2 -d '\\n' -I{{}} sh -c {{}} < {shlex.quote(str(commands))}",
        "run": [*run, "--no-rrd", "--out", str(folder / f"run-{r}")],
        "run_rrd": [*run, "--out", str(folder / f"run-rrd-{r}")],
        "rerun": [sys.executable, "-c", "import rerun, rerun.blueprint"],
        "python": [sys.executable, "-c", "pass"],
    }


def throughput(args: argparse.Namespace) -> int:
    cells = 16
    print(
        f"{cells} cells of {EXAMPLE.relative_to(ROOT)}; {os.cpu_count()} cores, "
        f"load average {os.getloadavg()[0]:.2f} at start"
    )
    walls: dict[str, list[float]] = {}
    cpus: dict[str, list[float]] = {}
    phases: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory(prefix="bench-campaign-") as tmp:
        folder = Path(tmp)
        environ = _env(folder / "pycache")
        commands = _xargs_commands(folder)
        first = 0 if args.no_warm_up else -1
        for r in range(first, args.repeat):  # round -1 fills the bytecode cache, untimed
            for key, cmd in _cases(folder, args.workers, commands, r).items():
                wall, cpu = _timed(cmd, environ, shell=isinstance(cmd, str))
                if r >= 0:
                    walls.setdefault(key, []).append(wall)
                    cpus.setdefault(key, []).append(cpu)
            for key in ("many", "one"):
                info = json.loads((folder / f"{key}-{r}" / "campaign.json").read_text())
                phases[key] = {"phases": info.get("phases"), "cpu_s": info.get("cpu_s")}
    print(f"load average {os.getloadavg()[0]:.2f} at the end")
    med = {key: statistics.median(values) for key, values in walls.items()}
    cpu_med = {key: statistics.median(values) for key, values in cpus.items()}

    def per_min(seconds: float) -> float:
        return 60.0 * cells / seconds

    rounds = ", ".join(f"{k} {[round(v, 2) for v in vs]}" for k, vs in walls.items())
    print(f"\nmedian of {args.repeat} interleaved rounds; every round, wall s: {rounds}\n")
    print("| case | wall s | CPU s (every process) | cells/min |")
    print("|---|---|---|---|")
    for key, what in (
        ("xargs", "xargs -P2 of bench run (baseline)"),
        ("many", f"bench campaign, {args.workers} workers, whole command"),
        ("one", "bench campaign, 1 worker, whole command"),
    ):
        print(f"| {what} | {med[key]:.2f} | {cpu_med[key]:.2f} | {per_min(med[key]):.0f} |")
    for key, what in (
        ("run", "bench run exp1 --bus virtual --no-report --no-rrd"),
        ("run_rrd", "bench run exp1 --bus virtual --no-report (recording)"),
        ("rerun", 'python -c "import rerun, rerun.blueprint"'),
        ("python", 'python -c "pass"'),
    ):
        print(f"| {what} | {med[key]:.2f} | {cpu_med[key]:.2f} | |")
    for key in ("many", "one"):
        print(f"\nlast round, {key}: phases (s since the process started) {phases[key]['phases']}")
        print(f"  CPU s {phases[key]['cpu_s']}")
    vs_xargs, two_vs_one = med["xargs"] / med["many"], med["one"] / med["many"]
    extra_wall = med["run_rrd"] - med["run"]
    rerun_import = med["rerun"] - med["python"]
    print()
    checks = [
        (f"campaign, {args.workers} workers", f"{per_min(med['many']):.0f} cells/min",
         per_min(med["many"]) >= TARGETS["cells_per_min"], ">= 150 cells/min"),
        ("campaign vs xargs -P2", f"{vs_xargs:.2f}x", vs_xargs >= TARGETS["vs_xargs"], ">= 3x"),
        (f"{args.workers} workers vs 1", f"{two_vs_one:.2f}x", two_vs_one >= TARGETS["two_vs_one"],
         ">= 1.8x"),
        ("bench run exp1 --no-rrd --no-report", f"{med['run']:.2f} s",
         med["run"] < TARGETS["run_s"], "< 1 s"),
        ("the recording on top of it", f"+{extra_wall:.2f} s (rerun's import alone "
         f"+{rerun_import:.2f} s)", extra_wall <= rerun_import + 0.1,
         "<= rerun's import, 0.1 s of grace"),
    ]  # fmt: skip
    for what, value, met, target in checks:
        print(f"- {what}: {value} (target {target}: {'MET' if met else 'NOT MET'})")
    return 0 if all(met for _, _, met, _ in checks) else 1


# -- Monte Carlo ------------------------------------------------------------------------------


def monte_carlo_file(folder: Path, cells: int) -> Path:
    """A campaign of ``cells`` lab cells of exp1 (lugre), each on a plant drawn around the lab
    rig (the campaign file's ``draws``)."""
    path = folder / "monte-carlo.toml"
    path.write_text(
        textwrap.dedent(f"""\
        name = "monte-carlo"
        description = "exp1 with lugre on {cells} plants drawn around the lab rig"
        scenarios = ["exp1"]
        controllers = ["lugre"]
        seeds = [1]
        bus = "virtual"
        mode = "lockstep"
        rrd = "failed"
        cell_timeout_s = 600
        max_cells = {cells}
        draw_seed = 2026

        [[perturb]]
        name = "plants"
        draws = {cells}
        "rig.mass_kg" = [0.8, 1.25]
        "friction.coulomb_force_N" = [0.9, 1.1]
        "friction.stiction_force_N" = [0.95, 1.1]
        "friction.sigma2_N_s_per_m" = [0.7, 1.3]
        """)
    )
    return path


def _role(proc: Any, client_pid: int) -> str | None:
    """client, forkserver (of the LocalCluster's workers), worker, host, or None (another)."""
    try:
        cmdline, parent = " ".join(proc.cmdline()), proc.ppid()
    except Exception:
        return None
    if "bench.campaign.host" in cmdline:
        return "host"
    if "multiprocessing.forkserver" in cmdline and parent == client_pid:
        return "forkserver"
    if "multiprocessing" in cmdline and "resource_tracker" not in cmdline:
        return "worker"
    return None


def _sample(client: Any, series: dict[tuple[str, int], list[tuple[int, int]]], done: int) -> None:
    """One RSS sample of the client and of each worker and host process under it."""
    import psutil

    try:
        children = client.children(recursive=True)
        procs = [(client, "client"), *((p, _role(p, client.pid)) for p in children)]
    except psutil.Error:
        return
    for proc, role in procs:
        if role is None:
            continue
        try:
            rss = proc.memory_info().rss
        except psutil.Error:
            continue
        series.setdefault((role, proc.pid), []).append((done, rss))


def monte_carlo(args: argparse.Namespace) -> int:
    import psutil

    cells = args.monte_carlo
    warm_at = max(1, min(50, cells // 10))
    print(
        f"Monte Carlo: {cells} cells of exp1 (60 s simulated, lugre), each on a drawn lab plant, "
        f'rrd = "failed", {args.workers} workers; {os.cpu_count()} cores, load average '
        f"{os.getloadavg()[0]:.2f} at start"
    )
    keep = args.out is not None
    folder = Path(args.out) if keep else Path(tempfile.mkdtemp(prefix="bench-monte-carlo-"))
    folder.mkdir(parents=True, exist_ok=True)
    out = folder / "campaign"
    try:
        environ = _env(folder / "pycache")
        path = monte_carlo_file(folder, cells)
        cmd = [sys.executable, "-m", "bench", "campaign", str(path), "--out", str(out)]
        cmd += ["--workers", str(args.workers), "--quiet"]
        # the bytecode cache first, with a campaign of two cells of the same file
        warm = folder / "warm.toml"
        warm.write_text(path.read_text().replace(f"draws = {cells}", "draws = 2"))
        _timed([*cmd[:4], str(warm), "--out", str(folder / "warm"), *cmd[7:]], environ)
        series: dict[tuple[str, int], list[tuple[int, int]]] = {}
        started = time.perf_counter()
        proc = subprocess.Popen(
            cmd, env=environ, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT
        )
        client = psutil.Process(proc.pid)
        runs = out / "runs"
        while proc.poll() is None:
            done = len([p for p in runs.iterdir() if p.name[0] != "."]) if runs.is_dir() else 0
            _sample(client, series, done)
            time.sleep(SAMPLE_S)
        wall = time.perf_counter() - started
        output = proc.stdout.read().decode(errors="replace") if proc.stdout else ""
        if proc.returncode not in (0, 1):
            print(output[-3000:])
            raise SystemExit(f"the campaign exited with {proc.returncode}")
        info = json.loads((out / "campaign.json").read_text())
        with (out / "results.csv").open() as f:
            rows = list(csv.DictReader(f))
        print(f"load average {os.getloadavg()[0]:.2f} at the end\n")
        print(next((line for line in output.splitlines() if " cells: " in line), output[-500:]))
        print(
            f"whole command: {wall:.1f} s, {60.0 * cells / wall:.0f} cells/min; outcomes "
            f"{info['outcomes']}; evidence of {len(list(runs.glob('*/report.html')))} cells "
            f"rebuilt in {info['evidence_s']:.1f} s; report.html "
            f"{(out / 'report.html').stat().st_size / 1024:.0f} KiB"
        )
        cell_cpu = [float(r["cpu_s"]) for r in rows if r.get("cpu_s")]
        print(f"phases (s since the process started): {info.get('phases')}")
        print(
            f"CPU s: client {info['cpu_s']['client']}, cells {info['cpu_s']['cells']} "
            f"(median {statistics.median(cell_cpu):.3f} per cell)"
        )
        print(
            f"\nresident memory, MiB, at the start, once warm ({warm_at} cells done), at a "
            "quarter, half, three quarters and all of the cells back (the client imports the "
            "table writers as the last cell is submitted), at the last sample, and its peak; "
            "growth: from warm to three quarters\n"
        )
        print("| process | pid | start | warm | 1/4 | 1/2 | 3/4 | all | last | peak | growth |")
        print("|---|---|---|---|---|---|---|---|---|---|---|")
        growths: dict[str, float] = {}
        for (role, pid), samples in sorted(series.items()):
            samples = [(d, r) for d, r in samples if r > 0]  # an exiting process reads 0
            if not samples:
                continue
            rss = [r for _, r in samples]

            def at(done: float, samples: list[tuple[int, int]] = samples) -> int:
                return next((r for d, r in samples if d >= done), samples[-1][1])

            marks = [at(warm_at), *(at(cells * q) for q in (0.25, 0.5, 0.75, 1.0))]
            growth = (marks[3] - marks[0]) / MIB
            growths[role] = max(growths.get(role, -1e9), growth)
            cols = " | ".join(f"{m / MIB:.0f}" for m in [rss[0], *marks, rss[-1], max(rss)])
            print(f"| {role} | {pid} | {cols} | {growth:+.1f} |")
        met = wall < MC_TARGET_S
        scope = "" if cells >= 1000 else f" (the target is for 1000 cells; {cells} ran)"
        print(
            f"\n- {cells} cells in {wall:.1f} s, report included (target for 1000 cells: "
            f"< {MC_TARGET_S:.0f} s: {'MET' if met else 'NOT MET'}{scope})"
        )
        print(f"- largest growth from warm to three quarters of the cells, MiB: {growths}")
        if keep:
            print(f"- the campaign folder: {out}")
        return 0 if met else 1
    finally:
        if not keep:
            shutil.rmtree(folder, ignore_errors=True)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="interleaved rounds (median)")
    parser.add_argument("--workers", type=int, default=2, help="workers of the fast engine run")
    parser.add_argument(
        "--monte-carlo", type=int, metavar="N", help="instead: one Monte-Carlo campaign of N cells"
    )
    parser.add_argument(
        "--no-warm-up",
        action="store_true",
        help="no untimed first round (the bytecode cache of PYTHONPYCACHEPREFIX is filled)",
    )
    parser.add_argument(
        "--out", help="--monte-carlo: keep the campaign in this folder (default: a temporary one)"
    )
    args = parser.parse_args()
    if args.monte_carlo is not None:
        if not 1 <= args.monte_carlo <= 100000:
            parser.error(f"--monte-carlo {args.monte_carlo}: valid: 1 to 100000")
        return monte_carlo(args)
    return throughput(args)


if __name__ == "__main__":
    sys.exit(main())
