"""Campaign throughput: cells per minute with 1 and 2 Dask workers, and the engine's overhead.

    python benchmarks/campaign.py [--cells 8] [--duration-s 1.6] [--repeat 3]

Method (every figure beside a baseline measured in this same run):
- the cells: a short lab-rig scenario (``--duration-s`` of simulated time, lockstep, virtual
  bus, no rerun recording) x the ``pid`` and ``lugre`` controllers x seeds, ``--cells`` in all;
- baseline, a plain loop: the same cells one after another in this process, each through the
  same worker function (:func:`bench.campaign.cell.run_cell`: one ``bench run`` subprocess,
  its run folder zipped), no Dask;
- the engine: ``bench campaign``'s :func:`bench.campaign.command.run_campaign` on a fresh
  ``LocalCluster`` of 1 and then 2 workers, wall time from the call to the last file written
  (cluster start, every cell, unpacking, results.parquet/csv, junit.xml, report.html);
- the engine's overhead: engine with 1 worker against the loop, in total and per cell, split
  into the start and stop of an empty LocalCluster of 1 worker and the writing of the table,
  JUnit file and report (each measured alone), and the rest.
The three measurements are interleaved, ``--repeat`` rounds, and the medians reported (every
round is printed too). The machine may be shared: the load average is printed.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import textwrap
import time
from pathlib import Path

os.environ["CI"] = "1"
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _campaign_file(folder: Path, cells: int, duration_s: float) -> Path:
    (folder / "short.toml").write_text(
        textwrap.dedent(f"""\
        name = "short"
        description = "benchmark cell"
        rig = "lab"
        duration_s = {duration_s}
        [start]
        position_mm = 199.5
        [trajectory]
        start_mm = 200.0
        [[trajectory.speed]]
        at_s = 0.0
        mm_per_s = 1.0
        [[load]]
        at_s = 0.0
        force_kN = 300.0
        """)
    )
    seeds = list(range(max(1, (cells + 1) // 2)))
    path = folder / "bench.toml"
    path.write_text(
        textwrap.dedent(f"""\
        name = "throughput"
        scenarios = ["short.toml"]
        controllers = ["pid", "lugre"]
        seeds = {seeds}
        rrd = false
        """)
    )
    return path


def main() -> int:
    from bench.campaign.cell import run_cell
    from bench.campaign.cells import expand
    from bench.campaign.command import CampaignOptions, run_campaign
    from bench.campaign.file import load_campaign

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cells", type=int, default=8, help="cells per measurement (even)")
    parser.add_argument(
        "--duration-s", type=float, default=1.6, help="simulated time of each cell (lockstep)"
    )
    parser.add_argument("--repeat", type=int, default=3, help="interleaved rounds (median)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-campaign-") as tmp:
        folder = Path(tmp)
        campaign = load_campaign(_campaign_file(folder, args.cells, args.duration_s))
        cells = expand(campaign)[: args.cells]
        n = len(cells)
        print(
            f"{n} cells: {campaign.scenarios[0]} ({args.duration_s} s simulated, "
            f"{round(args.duration_s / 0.08)} steps, lockstep, virtual, no rrd) x pid, lugre; "
            f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at start"
        )

        from distributed import Client, LocalCluster

        from bench.campaign.report import write_report
        from bench.campaign.results import write_junit, write_tables

        walls: dict[str, list[float]] = {k: [] for k in ("loop", "1", "2", "cluster", "results")}
        failed: list[str] = []
        for _ in range(args.repeat):  # interleaved: a change of the machine's load hits all
            started = time.perf_counter()
            outputs = [run_cell(cell) for cell in cells]
            walls["loop"].append(time.perf_counter() - started)
            failed += [o.cell_id for o in outputs if o.exit_code != 0]

            started = time.perf_counter()
            with (
                LocalCluster(
                    n_workers=1, threads_per_worker=1, host="127.0.0.1", dashboard_address=None
                ) as cluster,
                Client(cluster),
            ):
                pass
            walls["cluster"].append(time.perf_counter() - started)

            for workers in (1, 2):
                out = folder / f"out{workers}"
                options = CampaignOptions(out=out, workers=workers, progress=False)
                started = time.perf_counter()
                rows, _, info = run_campaign(campaign, cells, options)
                walls[str(workers)].append(time.perf_counter() - started)
                failed += [str(r["cell"]) for r in rows if r["outcome"] != "pass"]

            # the part of the overhead that is writing the table, JUnit file and report again
            started = time.perf_counter()
            write_tables(rows, out)
            write_junit(rows, out, campaign.name)
            write_report(rows, out, campaign, info)
            walls["results"].append(time.perf_counter() - started)
        print(f"load average {os.getloadavg()[0]:.1f} at the end")

    med = {key: statistics.median(values) for key, values in walls.items()}
    loop_s, cluster_s, results_s = med["loop"], med["cluster"], med["results"]
    engine = {1: med["1"], 2: med["2"]}

    def per_min(seconds: float) -> float:
        return 60.0 * n / seconds

    print()
    rounds = ", ".join(f"{k} {[round(v, 1) for v in vs]}" for k, vs in walls.items())
    print(f"median of {args.repeat} interleaved rounds; every round, s: {rounds}")
    print("| case | wall s | cells/min | vs loop |")
    print("|---|---|---|---|")
    print(f"| plain loop (baseline) | {loop_s:.1f} | {per_min(loop_s):.1f} | 1.00x |")
    for workers, wall in engine.items():
        print(
            f"| bench campaign, {workers} worker{'s' if workers > 1 else ''} | {wall:.1f} | "
            f"{per_min(wall):.1f} | {loop_s / wall:.2f}x |"
        )
    overhead = engine[1] - loop_s
    print()
    rest = overhead - cluster_s - results_s
    print(
        f"engine overhead, 1 worker vs loop: {overhead:+.1f} s in total "
        f"({100 * overhead / loop_s:+.0f} %), {overhead / n:+.2f} s per cell; of which "
        f"LocalCluster start+stop {cluster_s:.1f} s, results+junit+report {results_s:.1f} s, "
        f"the rest (Dask hand-off, unpacking) {rest:+.1f} s = {rest / n:+.2f} s per cell"
    )
    print(f"2 workers vs 1: {engine[1] / engine[2]:.2f}x on {os.cpu_count()} cores")
    if failed:
        print(f"cells that did not pass (figures still valid for throughput): {failed}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
