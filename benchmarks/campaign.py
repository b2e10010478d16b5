"""Campaign throughput: cells per minute with 1 and 2 Dask workers, and the engine's overhead.

    python benchmarks/campaign.py [--cells 8] [--duration-s 1.6]

Method (every figure beside a baseline measured in this same run):
- the cells: a short lab-rig scenario (``--duration-s`` of simulated time, lockstep, virtual
  bus, no rerun recording) x the ``pid`` and ``lugre`` controllers x seeds, ``--cells`` in all;
- baseline, a plain loop: the same cells one after another in this process, each through the
  same worker function (:func:`bench.campaign_cell.run_cell`: one ``bench run`` subprocess,
  its run folder zipped), no Dask;
- the engine: ``bench campaign``'s :func:`bench.campaign.run_campaign` on a fresh
  ``LocalCluster`` of 1 and then 2 workers, wall time from the call to the last file written
  (cluster start, every cell, unpacking, results.parquet/csv, junit.xml, report.html);
- the engine's overhead: engine with 1 worker against the loop, in total and per cell; the
  start and stop of an empty LocalCluster of 1 worker is measured alone to split it.
The machine is shared: the load average is printed, and figures are those of that load.
"""

from __future__ import annotations

import argparse
import os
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
    from bench.campaign import CampaignOptions, run_campaign
    from bench.campaign_cell import run_cell
    from bench.campaign_cells import expand
    from bench.campaign_file import load_campaign

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cells", type=int, default=8, help="cells per measurement (even)")
    parser.add_argument(
        "--duration-s", type=float, default=1.6, help="simulated time of each cell (lockstep)"
    )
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

        started = time.perf_counter()
        outputs = [run_cell(cell) for cell in cells]
        loop_s = time.perf_counter() - started
        failed = [o.cell_id for o in outputs if o.exit_code != 0]

        from distributed import Client, LocalCluster

        started = time.perf_counter()
        with (
            LocalCluster(
                n_workers=1, threads_per_worker=1, host="127.0.0.1", dashboard_address=None
            ) as cluster,
            Client(cluster),
        ):
            pass
        cluster_s = time.perf_counter() - started

        engine: dict[int, float] = {}
        for workers in (1, 2):
            options = CampaignOptions(out=folder / f"out{workers}", workers=workers, progress=False)
            started = time.perf_counter()
            rows, _, _ = run_campaign(campaign, cells, options)
            engine[workers] = time.perf_counter() - started
            failed += [str(r["cell"]) for r in rows if r["outcome"] != "pass"]
        print(f"load average {os.getloadavg()[0]:.1f} at the end")

    def per_min(seconds: float) -> float:
        return 60.0 * n / seconds

    print()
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
    print(
        f"engine overhead, 1 worker vs loop: {overhead:+.1f} s in total "
        f"({100 * overhead / loop_s:+.0f} %), {overhead / n:+.2f} s per cell; of which "
        f"LocalCluster start+stop alone: {cluster_s:.1f} s"
    )
    print(f"2 workers vs 1: {engine[1] / engine[2]:.2f}x on {os.cpu_count()} cores")
    if failed:
        print(f"cells that did not pass (figures still valid for throughput): {failed}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
