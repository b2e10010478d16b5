"""``bench compare RUN_A RUN_B``: did a controller change make things better or worse?

* The metrics of both runs side by side with their differences (B - A). Every metric has a
  direction (:data:`bench.scenario.metric_info.METRICS`: lower or higher is better, or either,
  for the final position, where a change is only a difference). B is *worse* when it moved the
  wrong way by more than the tolerance, *better* when it moved the right way by more:
  ``--tolerance 0.05`` (relative to |A|, default 5 %) and/or ``--tolerance NAME=VALUE`` (absolute,
  in the metric's unit) for one metric. A metric that A reached and B never reached (``null``,
  e.g. a settle time) is worse whatever the tolerance.
* The CAN streams' first divergence, per sender (bench, rig, controller; heartbeats aside): the
  first accepted frame whose payload differs, with its step, message and the signals that differ.
* An overlay report (:func:`bench.report.run_report.write_report` of both runs), written next to
  the runs (``compare-<A>-vs-<B>/`` in A's parent folder) or where ``-o`` says.

Exit code 0 when no metric got worse beyond the tolerance, 1 otherwise, 2 on bad input.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from itertools import zip_longest
from pathlib import Path
from typing import Any

from bench.record.export import Frame, frames
from bench.record.summary import check_summary, read_summary
from bench.scenario.metric_info import METRICS, info
from protocol.errors import ConfigError

SENDERS = ("Bench", "Rig", "Controller")
DEFAULT_TOLERANCE = 0.05


@dataclass(frozen=True)
class Tolerance:
    """Relative tolerance for every metric, absolute ones for named metrics."""

    relative: float = DEFAULT_TOLERANCE
    absolute: Mapping[str, float] = field(default_factory=dict)

    def allows(self, name: str, a: float, b: float) -> bool:
        """True when B is not worse than A beyond the tolerance (lower is better)."""
        return b - a <= self.slack(name, a)

    def slack(self, name: str, a: float) -> float:
        """How far B may move from A before it counts."""
        if name in self.absolute:
            return self.absolute[name]
        return self.relative * abs(a) + 1e-12


def parse_tolerance(values: Sequence[str] | None) -> Tolerance:
    """``["0.1", "final_error_mm=0.002"]`` -> :class:`Tolerance`.

    :raises ConfigError: a value that is not a finite number >= 0.
    """
    relative, absolute = DEFAULT_TOLERANCE, {}
    for text in values or ():
        name, sep, number = text.rpartition("=")
        try:
            value = float(number)
        except ValueError:
            value = math.nan
        if not math.isfinite(value) or value < 0:
            raise ConfigError(
                f"--tolerance {text!r}: expected a number >= 0 (relative, e.g. "
                "0.05) or NAME=VALUE (absolute, e.g. final_error_mm=0.002)"
            )
        judged = sorted(k for k, m in METRICS.items() if m.better != "either")
        if sep and name not in judged:
            raise ConfigError(
                f"--tolerance {text!r}: {name!r} is not a metric compare judges; valid: "
                f"{', '.join(judged)}"
            )
        if sep:
            absolute[name] = value
        else:
            relative = value
    return Tolerance(relative, absolute)


@dataclass(frozen=True)
class MetricRow:
    name: str
    a: Any
    b: Any
    difference: float | None
    worse: bool
    differs: bool
    better: bool = False


def compare_metrics(
    a: Mapping[str, Any], b: Mapping[str, Any], tolerance: Tolerance
) -> list[MetricRow]:
    """Every metric of A and B, with B - A and whether B got worse beyond ``tolerance``."""
    rows = []
    for name in [*a, *(k for k in b if k not in a)]:
        va, vb = a.get(name), b.get(name)
        numeric = all(isinstance(v, int | float) and not isinstance(v, bool) for v in (va, vb))
        diff = float(vb) - float(va) if numeric else None  # type: ignore[arg-type]
        worse = better = False
        direction = info(name).better
        if numeric and direction != "either":
            moved = float(vb) - float(va)  # type: ignore[arg-type]
            towards_worse = moved if direction == "lower" else -moved
            slack = tolerance.slack(name, float(va))  # type: ignore[arg-type]
            worse, better = towards_worse > slack, -towards_worse > slack
        elif direction != "either":  # reached in one run only (a settle time)
            worse = isinstance(va, int | float) and vb is None
            better = va is None and isinstance(vb, int | float)
        rows.append(MetricRow(name, va, vb, diff, worse, va != vb, better))
    return rows


@dataclass(frozen=True)
class Divergence:
    sender: str
    index: int  # frame number in the sender's stream
    step_a: int | None
    step_b: int | None
    message_a: str | None
    message_b: str | None
    signals: tuple[str, ...]

    def text(self) -> str:
        where = f"step {self.step_a if self.step_a is not None else self.step_b}"
        if self.message_a != self.message_b:
            return (
                f"{self.sender}: frame {self.index} ({where}): {self.message_a or 'none'} "
                f"in A, {self.message_b or 'none'} in B"
            )
        return (
            f"{self.sender}: frame {self.index} ({where}) {self.message_a}: "
            f"{', '.join(self.signals) or 'payload'} differ"
        )


def _streams(run_dir: Path) -> dict[str, list[Frame]]:
    out: dict[str, list[Frame]] = {s: [] for s in SENDERS}
    for frame in frames(run_dir):
        if not frame.name.startswith("Heartbeat_"):
            out.setdefault(frame.sender, []).append(frame)
    return out


def first_divergences(run_a: Path, run_b: Path) -> list[Divergence]:
    """Per sender, the first frame whose payload differs (none: the streams are identical)."""
    sa, sb = _streams(run_a), _streams(run_b)
    out = []
    for sender in sorted(set(sa) | set(sb), key=lambda s: (s not in SENDERS, s)):
        for i, (fa, fb) in enumerate(zip_longest(sa.get(sender, []), sb.get(sender, []))):
            if (
                fa is not None
                and fb is not None
                and (fa.frame_id, fa.data) == (fb.frame_id, fb.data)
            ):
                continue
            signals: tuple[str, ...] = ()
            if fa is not None and fb is not None and fa.name == fb.name:
                signals = tuple(
                    k
                    for k in fa.signals
                    if fa.signals.get(k) != fb.signals.get(k) and not k.startswith("E2E_")
                )
            out.append(
                Divergence(
                    sender,
                    i,
                    fa.step if fa else None,
                    fb.step if fb else None,
                    fa.name if fa else None,
                    fb.name if fb else None,
                    signals,
                )
            )
            break
    return out


def _summary(run: Path) -> dict[str, Any]:
    """A run's summary, of the shape compare relies on (a malformed one is bad input, exit 2)."""
    path = Path(run) / "summary.json"
    data = check_summary(read_summary(path), path)
    if "metrics" not in data:
        raise ConfigError(f"{path}: has no metrics table; not a run's summary")
    return data


@dataclass(frozen=True)
class Comparison:
    metrics: list[MetricRow]
    divergences: list[Divergence]
    report: Path | None

    @property
    def worse(self) -> list[str]:
        return [r.name for r in self.metrics if r.worse]

    @property
    def differing(self) -> list[str]:
        return [r.name for r in self.metrics if r.differs]

    @property
    def identical(self) -> bool:
        return not self.differing and not self.divergences


def compare_runs(
    run_a: Path, run_b: Path, tolerance: Tolerance | None = None, out_dir: Path | None = None
) -> Comparison:
    """Compare two run folders; ``out_dir`` gets the overlay report (None: no report)."""
    ma = _summary(run_a).get("metrics", {}) or {}
    mb = _summary(run_b).get("metrics", {}) or {}
    rows = compare_metrics(ma, mb, tolerance or Tolerance())
    divergences = first_divergences(Path(run_a), Path(run_b))
    report = None
    if out_dir is not None:
        from bench.report.run_report import write_report

        report = write_report([Path(run_a), Path(run_b)], out_dir)
    return Comparison(rows, divergences, report)


def _fmt(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


def render(c: Comparison, run_a: Path, run_b: Path) -> str:
    """The comparison as text: metrics table, divergences, verdict."""
    lines = [
        f"A: {run_a}",
        f"B: {run_b}",
        "",
        f"{'metric':30s} {'A':>14s} {'B':>14s} {'B - A':>14s}",
    ]
    for r in c.metrics:
        mark = (
            "  WORSE" if r.worse else "  better" if r.better else "  differs" if r.differs else ""
        )
        lines.append(
            f"{r.name:30s} {_fmt(r.a):>14s} {_fmt(r.b):>14s} {_fmt(r.difference):>14s}{mark}"
        )
    lines.append("")
    if c.divergences:
        lines.append("CAN streams diverge:")
        lines += [f"  {d.text()}" for d in c.divergences]
    else:
        lines.append("CAN streams: identical (heartbeats aside)")
    if c.identical:
        lines.append("no difference")
    else:
        lines.append(f"metrics that differ: {', '.join(c.differing) or 'none'}")
        lines.append(f"worse beyond the tolerance: {', '.join(c.worse) or 'none'}")
        better = [r.name for r in c.metrics if r.better]
        lines.append(f"better beyond the tolerance: {', '.join(better) or 'none'}")
    if c.report is not None:
        lines.append(f"report: {c.report}")
    return "\n".join(lines)


def add_cli(sub: argparse._SubParsersAction) -> None:
    """``bench compare RUN_A RUN_B [--tolerance ...] [-o DIR] [--no-report]``."""
    p = sub.add_parser(
        "compare",
        help="two runs side by side; exit 1 if B got worse",
        description="Metrics of RUN_A and RUN_B with their differences, the CAN "
        "streams' first divergence and an overlay report. Exit 1 when a metric "
        "got worse by more than the tolerance.",
    )
    p.add_argument("run_a", type=Path)
    p.add_argument("run_b", type=Path)
    p.add_argument(
        "--tolerance",
        action="append",
        metavar="REL|NAME=ABS",
        help=f"relative tolerance (default {DEFAULT_TOLERANCE}) or NAME=VALUE, "
        "absolute for one metric; repeatable",
    )
    p.add_argument(
        "-o",
        "--out",
        type=Path,
        help="folder of the overlay report (default: compare-<A>-vs-<B>/ beside run A)",
    )
    p.add_argument("--no-report", action="store_true", help="no overlay report")
    p.set_defaults(func=_do_compare)


def default_out(run_a: Path, run_b: Path) -> Path:
    """Where the overlay report goes without ``-o``: beside run A, never the current folder."""
    a, b = Path(run_a).resolve(), Path(run_b).resolve()
    return a.parent / f"compare-{a.name}-vs-{b.name}"


def _do_compare(args: argparse.Namespace) -> int:
    tolerance = parse_tolerance(args.tolerance)
    out = None if args.no_report else (args.out or default_out(args.run_a, args.run_b))
    c = compare_runs(args.run_a, args.run_b, tolerance, out)
    print(render(c, args.run_a, args.run_b))
    return 1 if c.worse else 0
