"""``bench runs``: past runs newest first, read from summaries of every age and state."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from bench.cli import main
from bench.record.runs import find_runs, format_table, read_run


def _run(root: Path, name: str, summary: object | str, mtime: float | None = None) -> Path:
    folder = root / name
    folder.mkdir(parents=True)
    path = folder / "summary.json"
    path.write_text(summary if isinstance(summary, str) else json.dumps(summary))
    if mtime is not None:
        os.utime(path, (mtime, mtime))
    return path


CURRENT = {
    "started_at": "2026-12-16T08:00:00.000Z",
    "scenario": "exp2",
    "controller": "pid",
    "outcome": "fail",
    "reasons": ["settle_time_s 3.36 > 3"],
    "metrics": {"settle_time_s": 3.36, "final_error_mm": 0.0001},
}
OLDER = {  # the summary before outcome/reasons and started_at
    "scenario": "exp1",
    "controller": "lugre",
    "verdict": "pass",
    "metrics": {"settle_time_s": 1.44, "final_error_mm": 0.031},
}


def test_runs_are_listed_newest_first_with_their_figures(tmp_path: Path) -> None:
    _run(tmp_path, "old", OLDER, mtime=1_700_000_000)  # 2023-11-14, from the file's time
    _run(tmp_path, "campaign/runs/cell-1", CURRENT)
    _run(tmp_path, "newest", {**CURRENT, "started_at": "2026-12-16T09:00:00Z", "outcome": "pass"})
    rows = find_runs(tmp_path)
    assert [r.folder.name for r in rows] == ["newest", "cell-1", "old"]
    old = rows[-1]
    assert (old.outcome, old.settle_time_s, old.final_error_mm) == ("pass", 1.44, 0.031)
    assert old.started.year == 2023
    table = format_table(rows, tmp_path).splitlines()
    assert table[0].split()[:3] == ["started", "(UTC)", "scenario"]
    assert table[2].split() == [
        "2026-12-16", "08:00:00", "exp2", "pid", "fail", "3.36", "0.0001", "campaign/runs/cell-1"
    ]  # fmt: skip


@pytest.mark.parametrize(
    "content, outcome",
    [
        ("{ not json", "(not JSON summary)"),
        ("[1, 2]", "(not JSON summary)"),
        (json.dumps({"scenario": 3, "metrics": {"settle_time_s": "soon"}}), "-"),
        (json.dumps({"metrics": {"settle_time_s": None, "final_error_mm": True}}), "-"),
    ],
)
def test_a_bad_summary_still_gets_a_line(tmp_path: Path, content: str, outcome: str) -> None:
    row = read_run(_run(tmp_path, "bad", content))
    assert row.outcome == outcome
    assert row.settle_time_s is None and row.final_error_mm is None
    assert "bad" in format_table([row], tmp_path)


def test_bench_runs_prints_the_table_and_limits_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _run(tmp_path, "a", OLDER, mtime=1_700_000_000)
    _run(tmp_path, "b", CURRENT)
    assert main(["runs", str(tmp_path), "-n", "1"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 2 and lines[1].endswith(" b")


def test_bench_runs_on_an_empty_folder_says_so(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["runs", str(tmp_path)]) == 0
    assert capsys.readouterr().out == f"no runs under {tmp_path}\n"


@pytest.mark.parametrize(
    "argv, message",
    [
        (["runs", "no/such/folder"], "DIR 'no/such/folder' is not a folder"),
        (["runs", ".", "--limit", "0"], "--limit 0 is out of range (at least 1)"),
    ],
)
def test_bench_runs_refuses_bad_input_with_one_line(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and message in err[0]


def test_bench_runs_lists_runs_under_several_folders_once(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Runs written with ``--out`` elsewhere: name their folders (or one above them)."""
    _run(tmp_path / "recordings", "a", OLDER, mtime=1_700_000_000)
    _run(tmp_path / "elsewhere", "b", CURRENT)
    _run(tmp_path / "elsewhere", "c", {**CURRENT, "started_at": "2026-12-16T09:00:00Z"})
    dirs = [
        str(tmp_path / "recordings"),
        str(tmp_path / "elsewhere"),
        str(tmp_path / "elsewhere" / "b"),
    ]
    assert main(["runs", *dirs]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line.rsplit(" ", 1)[-1] for line in lines[1:]] == [
        str(tmp_path / "elsewhere" / "c"),
        str(tmp_path / "elsewhere" / "b"),  # under two of the DIRs: listed once
        str(tmp_path / "recordings" / "a"),
    ]
    assert main(["runs", str(tmp_path / "recordings"), str(tmp_path / "nowhere")]) == 2


def test_bench_minus_v_tells_what_the_bench_does(tmp_path: Path) -> None:
    """-v: start-up, the nodes, step milestones, the files written; no library's chatter (the
    font lookups of matplotlib) below -vvv."""
    import subprocess
    import sys

    from tests.support import env

    argv = ["run", "exp1", "--out", str(tmp_path / "r"), "--no-rrd"]
    done = subprocess.run(
        [sys.executable, "-m", "bench", "-vv", *argv], capture_output=True, text=True,
        env=env(), timeout=300, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    log = [line for line in done.stderr.splitlines() if " INFO " in line or " DEBUG " in line]
    text = "\n".join(log)
    for said in ("start-up: exp1 with lugre", "node rig started", "node controller started",
                 " of 750 (t = ", "files written in", "report written: "):  # fmt: skip
        assert said in text, (said, text)
    assert all(line.split(" ", 1)[0].split(".")[0] in ("bench", "protocol") for line in log), log
