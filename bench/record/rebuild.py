"""Evidence on demand: a run's rerun recording rebuilt from what it leaves in any case.

The evidence of a run is its ``can.log`` (every frame on the bus) and ``scenario.toml``; the
per-step series the bench derived are in ``series.npz`` and its verdict in ``summary.json``.
:func:`rebuild_rrd` replays the log through the bench's own :class:`bench.record.recorder.Recorder`
(the same decoding, step assignment and entity paths as during the run), adds the derived series,
the tolerance bands and the verdict's reasons as events, and writes ``run.rrd``: what a run that
recorded while it ran shows, without the live events of the loop (the reasons stand for them).
``bench record RUN`` is the command.
"""

from __future__ import annotations

import json
import math
import shutil
import tempfile
import tomllib
import uuid
from pathlib import Path
from typing import Any

import numpy as np

from bench.scenario.settling import SETTLE_BAND_MM, SITE_TOLERANCE_MM
from protocol.errors import ConfigError

DERIVED = ("reference_mm", "error_mm", "thrust_kN", "command_latency_ms", "sync_jitter_ms")


def _read(folder: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """``(summary, scenario)`` of a run folder; ConfigError naming what is missing."""
    for name in ("can.log", "scenario.toml"):
        if not (folder / name).is_file():
            raise ConfigError(f"{folder}: no {name}; not a run folder of the bench")
    try:
        scenario = tomllib.loads((folder / "scenario.toml").read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise ConfigError(f"{folder / 'scenario.toml'}: unreadable: {err}") from None
    try:
        summary = json.loads((folder / "summary.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        summary = {}
    return (summary if isinstance(summary, dict) else {}), scenario


def rebuild_rrd(folder: Path, out: Path | None = None) -> Path:
    """Write ``run.rrd`` of the run in ``folder`` (to ``out``, default ``folder/run.rrd``)."""
    import can

    from bench.record.recorder import Recorder

    folder = Path(folder)
    summary, scenario = _read(folder)
    period_s = float(summary.get("period_s") or scenario.get("period_s") or 0.0)
    if not (math.isfinite(period_s) and period_s > 0):
        raise ConfigError(f"{folder}: no period_s in summary.json or scenario.toml")
    lockstep = summary.get("mode", "lockstep") == "lockstep"
    target = Path(out) if out is not None else folder / "run.rrd"
    with tempfile.TemporaryDirectory(prefix="bench-record-", dir=target.parent) as tmp:
        recorder = Recorder(
            Path(tmp),
            run_name=f"{summary.get('scenario', scenario.get('name'))} / "
            f"{summary.get('controller', '?')}",
            recording_id=uuid.uuid4().hex,
            period_s=period_s,
            rrd=True,
            simulated_time=False,
        )
        assert recorder.rerun is not None
        last_step = int(summary.get("steps") or round(float(scenario["duration_s"]) / period_s))
        final = (scenario.get("expect") or {}).get("final_error_mm_max")
        recorder.rerun.log_tolerance_bands(
            {"settle": SETTLE_BAND_MM, "site": SITE_TOLERANCE_MM, "final": final},
            last_step,
            period_s,
        )
        step = 0
        with can.LogReader(folder / "can.log") as reader:
            for msg in reader:
                if lockstep:  # stamped with k·T: the step being run
                    now = round(msg.timestamp / period_s)
                    if now != step:
                        recorder.step_done(step)
                        step = now
                recorder.current_step = step
                decoded = recorder.frame(msg)
                if not lockstep and decoded is not None and decoded.name == "BenchSync":
                    now = int(decoded.signals["Step"])
                    if now != step:
                        recorder.step_done(step)
                        step = now
        _derived(recorder, folder)
        for reason in summary.get("reasons") or []:
            recorder.event(min(step, last_step), f"{summary.get('outcome')}: {reason}", "ERROR")
        recorder.step_done(step)
        recorder.close()
        shutil.move(str(Path(tmp) / "run.rrd"), target)
    return target


def _derived(recorder: Any, folder: Path) -> None:
    path = folder / "series.npz"
    if not path.is_file():
        return
    with np.load(path) as data:
        steps = data["step"] if "step" in data.files else None
        for name in DERIVED:
            if name not in data.files or steps is None:
                continue
            for k, value in zip(steps, data[name], strict=False):
                if math.isfinite(float(value)):
                    recorder.derived(name, int(k), float(value))


def add_cli(sub: Any) -> None:
    p = sub.add_parser(
        "record",
        help="rebuild a run's rerun recording (run.rrd) from its can.log and scenario.toml",
        description="Rebuild RUN/run.rrd from the run's can.log and scenario.toml (with its "
        "series.npz and summary.json when present): the recording of a run that ran without "
        'one (--no-rrd, a campaign\'s rrd = "failed").',
    )
    p.add_argument("run", type=Path, help="run folder")
    p.add_argument("--out", type=Path, help="where to write the recording (default RUN/run.rrd)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing run.rrd")
    p.set_defaults(func=_do_record)


def _do_record(args: Any) -> int:
    folder = Path(args.run)
    if not folder.is_dir():
        raise ConfigError(f"{folder}: no such run folder")
    target = Path(args.out) if args.out else folder / "run.rrd"
    if target.exists() and not args.overwrite:
        raise ConfigError(f"{target} exists; give --overwrite to replace it")
    print(f"recording: {rebuild_rrd(folder, target)}")
    return 0
