"""A campaign's results: one row per cell, written as Parquet, CSV and JUnit XML, and each
cell's folder ``runs/<cell>/`` (its returned run folder and ``cell.json``, read by ``--resume``).

The row of a cell comes from the exit code of its ``bench run`` and its ``summary.json``, read
through :func:`read_summary`, which accepts both the ``outcome``/``reasons`` summary and the
older ``verdict``/``failures`` one.
"""

from __future__ import annotations

import csv
import io
import json
import math
import shutil
import signal
import uuid
import xml.etree.ElementTree as ET
import zipfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from bench.campaign.cell import LOG_NAME, CellOutput, read_json
from bench.campaign.cells import CellSpec

OUTCOMES = ("pass", "fail", "config-error", "error")
EXIT_OUTCOME = {0: "pass", 1: "fail", 2: "config-error", 3: "error"}
NOT_RUN = ("config-error", "error")  # the cell could not run: not the DUT's verdict
TEXT_COLUMNS = (
    "cell",
    "scenario",
    "controller",
    "perturb",
    "outcome",
    "reasons",
    "worker",
    "version",
    "dbc_sha256",
    "bus",
    "mode",
    "run_folder",
)
INT_COLUMNS = ("seed", "draw", "exit_code", "attempts")
FLOAT_COLUMNS = ("wall_s", "run_wall_s", "cpu_s")
FIXED_COLUMNS = (
    "cell",
    "scenario",
    "controller",
    "seed",
    "perturb",
    "draw",
    "outcome",
    "reasons",
    "exit_code",
    "wall_s",
    "run_wall_s",
    "cpu_s",
    "attempts",
    "worker",
    "version",
    "dbc_sha256",
    "bus",
    "mode",
    "run_folder",
)
REASON_SEPARATOR = " | "

Row = dict[str, Any]


def read_summary(
    summary: Mapping[str, Any] | None,
) -> tuple[str | None, list[str], dict[str, float | None]]:
    """``(outcome, reasons, metrics)`` of a ``summary.json``; outcome None if it has none.

    Reads ``outcome``/``reasons`` and, failing those, ``verdict``/``failures`` (where
    ``verdict = "running"`` means the run never finished).
    """
    if not summary:
        return None, [], {}
    outcome = summary.get("outcome")
    if outcome not in OUTCOMES:
        verdict = summary.get("verdict")
        outcome = verdict if verdict in ("pass", "fail") else None
    reasons = summary.get("reasons")
    if not isinstance(reasons, list):
        reasons = summary.get("failures")
    metrics_raw = summary.get("metrics")
    metrics = (
        {str(k): _number(v) for k, v in metrics_raw.items()}
        if isinstance(metrics_raw, dict)
        else {}
    )
    return outcome, [str(r) for r in reasons or []], metrics


def _number(value: Any) -> float | None:
    if isinstance(value, bool):
        return float(value)
    if isinstance(value, int | float) and math.isfinite(value):
        return float(value)
    return None


def _last_line(text: str) -> str:
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    return lines[-1] if lines else ""


def judge_output(spec: CellSpec, output: CellOutput) -> tuple[str, list[str]]:
    """The cell's outcome and reasons: the exit code decides, the summary explains."""
    summary_outcome, reasons, _ = read_summary(output.summary)
    code = output.exit_code
    if output.timed_out:
        return "error", [
            (
                f"the cell ran past its timeout of {spec.timeout_s:g} s; its process "
                "group was stopped (SIGINT, then SIGKILL)"
            ),
            *reasons,
        ]
    if code is None:
        return "error", ["no bench run process was started", *reasons]
    if code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = str(-code)
        tail = _last_line(output.log_tail)
        return "error", [
            f"the bench run died by signal {name}" + (f"; its last words: {tail}" if tail else ""),
            *reasons,
        ]
    outcome = EXIT_OUTCOME.get(code)
    if outcome is None:
        return "error", [
            (f"the bench run exited with code {code}: {_last_line(output.log_tail)}"),
            *reasons,
        ]
    if output.summary is None:
        reasons = [f"no summary.json; {_last_line(output.log_tail)}"]
    elif summary_outcome is None and outcome != "pass":
        reasons = reasons or [_last_line(output.log_tail)]
    elif outcome != "pass" and not reasons:
        reasons = [_last_line(output.log_tail)]
    return outcome, reasons


def base_row(spec: CellSpec) -> Row:
    """The columns of a cell known before it runs."""
    row: Row = {
        "cell": spec.cell_id,
        "scenario": spec.scenario.name,
        "controller": spec.controller,
        "seed": spec.seed,
        "perturb": spec.perturb,
        "draw": spec.draw,
        "bus": spec.bus,
        "mode": spec.mode,
        "run_folder": f"runs/{spec.cell_id}",
    }
    row.update({f"factor.{key}": value for key, value in spec.factors})
    return row


def make_row(spec: CellSpec, output: CellOutput, attempts: int | None) -> Row:
    outcome, reasons = judge_output(spec, output)
    _, _, metrics = read_summary(output.summary)
    run_wall = (output.summary or {}).get("wall_s")
    row = base_row(spec)
    row.update(
        outcome=outcome,
        reasons=REASON_SEPARATOR.join(reasons),
        exit_code=output.exit_code,
        wall_s=round(output.wall_s, 3),
        run_wall_s=_number(run_wall),
        cpu_s=None if output.cpu_s is None else round(output.cpu_s, 3),
        attempts=attempts,
        worker=output.worker,
        version=output.identity.get("version"),
        dbc_sha256=output.identity.get("dbc_sha256"),
    )
    row.update(metrics)
    return row


def error_row(spec: CellSpec, reason: str, attempts: int | None = None) -> Row:
    """The row of a cell that produced no output (its worker died, the campaign stopped)."""
    row = base_row(spec)
    row.update(outcome="error", reasons=reason, attempts=attempts)
    return row


def columns(rows: Sequence[Row]) -> list[str]:
    """Fixed columns, then every factor, then every metric, in order of first appearance."""
    seen: dict[str, None] = dict.fromkeys(FIXED_COLUMNS)
    for row in rows:
        seen.update(dict.fromkeys(k for k in row if k.startswith("factor.")))
    for row in rows:
        seen.update(dict.fromkeys(row))
    return list(seen)


def exit_code(rows: Sequence[Row]) -> int:
    """0 every cell passed, 1 some failed, 3 some could not run (3 wins over 1)."""
    outcomes = {row.get("outcome") for row in rows}
    if outcomes & set(NOT_RUN):
        return 3
    return 1 if "fail" in outcomes else 0


def _filled(rows: Sequence[Row], names: Sequence[str]) -> list[Row]:
    """Rows with every column; factors a perturbation does not set are 1.0 (nominal)."""
    return [
        {name: row.get(name, 1.0 if name.startswith("factor.") else None) for name in names}
        for row in rows
    ]


def import_table_writers() -> None:
    """Import what :func:`write_tables` needs: pyarrow's Parquet writer, and pandas, which
    pyarrow imports (when it is installed) at its first array; half a second, worth spending in
    a thread while the last cells run."""
    import pyarrow as pa
    import pyarrow.parquet

    pa.array([0.0])


def write_tables(rows: Sequence[Row], out: Path) -> tuple[Path, Path]:
    """``results.parquet`` and ``results.csv`` in ``out``."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    names = columns(rows)
    full = _filled(rows, names)

    def arrow_type(name: str) -> pa.DataType:
        if name in TEXT_COLUMNS:
            return pa.string()
        return pa.int64() if name in INT_COLUMNS else pa.float64()

    schema = pa.schema([(name, arrow_type(name)) for name in names])
    table = pa.Table.from_pylist(full, schema=schema)
    parquet = out / "results.parquet"
    pq.write_table(table, parquet)
    csv_path = out / "results.csv"
    with csv_path.open("w", newline="", encoding="utf-8") as f:
        writer = csv.DictWriter(f, fieldnames=names)
        writer.writeheader()
        writer.writerows({k: "" if v is None else v for k, v in row.items()} for row in full)
    return parquet, csv_path


def write_junit(rows: Sequence[Row], out: Path, name: str) -> Path:
    """``junit.xml``: one test case per cell; fail = failure, could not run = error."""
    suite = ET.Element(
        "testsuite",
        name=name,
        tests=str(len(rows)),
        failures=str(sum(r["outcome"] == "fail" for r in rows)),
        errors=str(sum(r["outcome"] in NOT_RUN for r in rows)),
        skipped="0",
        time=f"{sum(r.get('wall_s') or 0.0 for r in rows):.3f}",
    )
    for row in rows:
        case = ET.SubElement(
            suite,
            "testcase",
            classname=f"{name}.{row['scenario']}",
            name=row["cell"],
            time=f"{row.get('wall_s') or 0.0:.3f}",
        )
        props = ET.SubElement(case, "properties")
        for key in ("controller", "seed", "perturb", "run_folder"):
            ET.SubElement(props, "property", name=key, value=str(row.get(key)))
        reasons = str(row.get("reasons") or "")
        first = reasons.split(REASON_SEPARATOR)[0]
        if row["outcome"] == "fail":
            ET.SubElement(case, "failure", message=first, type="fail").text = reasons.replace(
                REASON_SEPARATOR, "\n"
            )
        elif row["outcome"] in NOT_RUN:
            ET.SubElement(
                case, "error", message=first, type=str(row["outcome"])
            ).text = reasons.replace(REASON_SEPARATOR, "\n")
        ET.SubElement(case, "system-out").text = f"run folder: {row['run_folder']}"
    root = ET.Element("testsuites", name=name)
    root.append(suite)
    ET.indent(root)
    path = out / "junit.xml"
    ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)
    return path


# -- the campaign folder -------------------------------------------------------------------

CELL_FILE = "cell.json"


def write_cell_folder(
    out: Path, spec: CellSpec, row: Row, output: CellOutput | None, note: str = ""
) -> None:
    """Unpack a cell's returned run folder into ``out/runs/<cell>`` (atomically replaced)."""
    runs = out / "runs"
    part = runs / f".{spec.cell_id}.part-{uuid.uuid4().hex[:8]}"
    part.mkdir(parents=True)
    if output is not None:
        with zipfile.ZipFile(io.BytesIO(output.folder_zip)) as zf:
            zf.extractall(part)
    if note:
        (part / LOG_NAME).write_text(note + "\n", encoding="utf-8")
    final = runs / spec.cell_id
    _name_client_folder(part / "summary.json", final, row)
    (part / CELL_FILE).write_text(
        json.dumps(
            {
                "cell": spec.cell_id,
                "fingerprint": spec.fingerprint,
                "row": row,
                "pid": None if output is None else output.pid,
            },
            indent=2,
            default=str,
        )
        + "\n"
    )
    if final.exists():
        shutil.rmtree(final)
    part.rename(final)


def _name_client_folder(path: Path, final: Path, row: Row) -> None:
    """The summary names where its run folder is on the client (and, under ``campaign``, the
    worker's scratch folder it was written in, the worker, its version and DBC hash)."""
    summary = read_json(path)
    if summary is None:
        return
    summary["campaign"] = {
        "cell": row["cell"],
        "worker": row.get("worker"),
        "worker_folder": summary.get("folder"),
        "version": row.get("version"),
        "dbc_sha256": row.get("dbc_sha256"),
    }
    summary["folder"] = str(final.resolve())
    path.write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")


def completed_row(out: Path, spec: CellSpec) -> Row | None:
    """The row of a cell whose run folder is complete: the same cell, judged pass or fail."""
    folder = out / "runs" / spec.cell_id
    record = read_json(folder / CELL_FILE)
    if record is None or record.get("fingerprint") != spec.fingerprint:
        return None
    row = record.get("row")
    if not isinstance(row, dict) or row.get("outcome") not in ("pass", "fail"):
        return None
    return row if (folder / "summary.json").is_file() else None


def update_record(out: Path, spec: CellSpec, row: Row) -> None:
    path = out / "runs" / spec.cell_id / CELL_FILE
    record = read_json(path)
    if record is not None:
        record["row"] = row
        path.write_text(json.dumps(record, indent=2, default=str) + "\n")
