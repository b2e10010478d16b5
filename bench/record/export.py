"""Per-step series of a run, from its evidence: the CAN log decoded with the project's codec.

``load_series(run_dir)`` reads ``can.log`` (python-can's candump format) and the resolved
``scenario.toml`` of a run folder and returns one array per column, indexed by the step k of the
bench's clock (t_k = k T); NaN where no frame of that step arrived. The frames go through the same
receiver as during the run (E2E CRC and alive counters), so a corrupted or replayed frame counts
for nothing here either.

Columns (units in the names):

* ``step``, ``t_s``; ``reference_mm``: the bench's own reference r(t_k) from the scenario
  (:meth:`bench.scenario.load.Scenario.reference_mm`: x_d(0) plus the integral of the operator's
  piecewise-constant speed, unsmoothed); ``position_mm``: the encoder (``RigFeedback``);
  ``error_mm`` = ``position_mm`` - ``reference_mm``.
* The command actually sent: ``thrust_pressure_MPa`` (``ThrustCmd``), ``thrust_enable``,
  ``thrust_kN`` = pressure x piston area x driven cylinders of the rig (the run folder's
  ``rig.toml``, else the scenario's rig file), ``thrust_min_kN``/``thrust_max_kN`` (the rig's
  bounds) and ``saturation`` (0 inside, 1 at the lower, 2 at the upper bound, within the DBC's
  0.001 MPa resolution).
* Gauges: ``thrust_gauge_MPa``, ``load_gauge_MPa`` (``RigPressures``); the bench's soil load
  ``load_cmd_kN`` (``LoadCmd``) and the operator's ``desired_speed_mm_per_s``.
* The DUT's own word (``ControllerDiag``), prefixed ``dut_``; the emulator's truth
  (``RigTruth``), prefixed ``truth_`` (absent on a real rig: all NaN).

``bench export RUN [--format csv|parquet] [-o FILE]`` writes these columns, one row per step;
``--format mf4|blf|asc`` writes the raw bus (and, in MF4, its decoded signals) for the
automotive tools instead (:mod:`bench.record.can_logs`).
"""

from __future__ import annotations

import argparse
import csv
import math
import tomllib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

import can
import numpy as np

from bench.record.can_logs import LOG_FORMATS, write_bus_log
from bench.scenario import node_inputs
from bench.scenario.load import Scenario, load_scenario
from protocol import codec
from protocol.errors import ConfigError

PRESSURE_RESOLUTION_MPA = 0.001

#: (message, signal) -> column
COLUMNS: dict[tuple[str, str], str] = {
    ("RigFeedback", "EncoderPosition"): "position_mm",
    ("RigFeedback", "RigState"): "rig_state",
    ("ThrustCmd", "ThrustPressure"): "thrust_pressure_MPa",
    ("ThrustCmd", "ThrustEnable"): "thrust_enable",
    ("ThrustCmd", "GroupMask"): "group_mask",
    ("RigPressures", "ThrustPressure"): "thrust_gauge_MPa",
    ("RigPressures", "LoadPressure"): "load_gauge_MPa",
    ("LoadCmd", "LoadForce"): "load_cmd_kN",
    ("OperatorSetpoint", "DesiredSpeed"): "desired_speed_mm_per_s",
    ("ControllerDiag", "DesiredPosition"): "dut_desired_position_mm",
    ("ControllerDiag", "DesiredSpeed"): "dut_desired_speed_mm_per_s",
    ("ControllerDiag", "PositionError"): "dut_position_error_mm",
    ("ControllerDiag", "SpeedError"): "dut_speed_error_mm_per_s",
    ("ControllerDiag", "ThrustForce"): "dut_thrust_kN",
    ("ControllerDiag", "LoadEstimate"): "dut_load_estimate_kN",
    ("ControllerDiag", "FrictionEstimate"): "dut_friction_estimate_kN",
    ("ControllerDiag", "BristleEstimate"): "dut_bristle_estimate_um",
    ("ControllerDiag", "J1Estimate"): "dut_j1_estimate_MN_per_m",
    ("ControllerDiag", "J2Estimate"): "dut_j2_estimate_MN_s_per_m",
    ("ControllerDiag", "VelocityEstimate"): "dut_velocity_estimate_mm_per_s",
    ("ControllerDiag", "ThrustSaturation"): "dut_saturation",
    ("ControllerDiag", "AdaptationFrozen"): "dut_adaptation_frozen",
    ("RigTruth", "TruePosition"): "truth_position_mm",
    ("RigTruth", "TrueVelocity"): "truth_velocity_mm_per_s",
    ("RigTruth", "FrictionForce"): "truth_friction_kN",
    ("RigTruth", "BristleDeflection"): "truth_bristle_um",
    ("RigTruth", "LoadForce"): "truth_load_kN",
    ("RigTruth", "ThrustForce"): "truth_thrust_kN",
}
MESSAGES = frozenset(m for m, _ in COLUMNS)
FIRST = (
    "step",
    "t_s",
    "reference_mm",
    "position_mm",
    "error_mm",
    "thrust_kN",
    "thrust_pressure_MPa",
)
FORMATS = ("csv", "parquet", *LOG_FORMATS)


def run_scenario_of(run_dir: Path) -> Scenario:
    """The resolved scenario of a run folder (``scenario.toml``)."""
    path = Path(run_dir) / "scenario.toml"
    if not path.is_file():
        raise ConfigError(f"{run_dir}: not a run folder (no scenario.toml)")
    return load_scenario(str(path))


def _rig_doc(run_dir: Path, scenario: Scenario) -> dict:
    """The rig file the emulator ran (the run folder's ``rig.toml``), else the scenario's."""
    path = Path(run_dir) / "rig.toml"
    if not path.is_file():
        try:
            path = node_inputs.rig_source(scenario)
        except ConfigError as err:
            raise ConfigError(f"{run_dir}: no rig.toml and {err}") from err
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as err:
        raise ConfigError(f"{path}: cannot read the rig file: {err}") from err


def thrust_geometry(run_dir: Path, scenario: Scenario) -> tuple[float, list[int], float]:
    """(piston area m^2, cylinders per group, maximum thrust pressure MPa) of the run's rig."""
    thrust = _rig_doc(run_dir, scenario).get("thrust", {})
    try:
        area = math.pi * 0.25 * float(thrust["piston_diameter_m"]) ** 2
        groups = [int(n) for n in thrust["cylinder_groups"]]
        p_max = float(thrust["thrust_pressure_max_Pa"]) / 1e6
    except (KeyError, TypeError, ValueError) as err:
        raise ConfigError(f"{run_dir}: the rig file has no usable [thrust] table ({err})") from err
    return area, groups, p_max


def _numeric(db: codec.ProtocolDatabase, message: str, signal: str, value: object) -> float:
    if isinstance(value, str):
        choices: Mapping[int, object] = db.message(message).get_signal_by_name(signal).choices or {}
        return float(next(k for k, v in choices.items() if str(v) == value))
    return float(value)  # type: ignore[arg-type]


@dataclass(frozen=True)
class Frame:
    """One accepted frame of a CAN log, filed to the step it belongs to."""

    index: int  # position in the log (all frames, accepted or not)
    step: int
    sender: str
    name: str
    signals: dict[str, codec.SignalValue]
    frame_id: int
    data: bytes


def _log_messages(path: Path) -> Iterator[can.Message]:
    """The frames of the candump log ``path`` (python-can's reader).

    :raises ConfigError: a line python-can cannot read, named by its number (the log is the run's
        evidence: a damaged one is bad input, not a crash).
    """
    count = 0
    try:
        with can.LogReader(str(path)) as reader:
            for msg in reader:
                yield msg
                count += 1
    except (UnicodeDecodeError, ValueError) as err:  # raised by the reader, not by the consumer
        raise ConfigError(
            f"{path}: not a candump log after frame {count} (python-can: {err}); "
            "the run folder's log is damaged"
        ) from None


def frames(run_dir: Path) -> Iterator[Frame]:
    """The accepted frames of ``run_dir``'s CAN log in order, each with its step.

    Step of a frame: ``BenchSync``'s own; frames with ``Step`` the nearest full step to the
    bench's; ``ControllerDiag`` by ``DiagStep`` near the last ``ThrustCmd``; ``RigTruth`` and the
    heartbeats with their sender's last stepped frame; ``OperatorSetpoint`` the bench's step.
    """
    path = Path(run_dir) / "can.log"
    if not path.is_file():
        raise ConfigError(f"{run_dir}: no can.log in the run folder")
    db = codec.load()
    receiver = codec.Receiver(db, max_counter_jump=codec.COUNTER_MODULO - 2)
    last = {"Bench": 0, "Rig": 0, "Controller": 0}
    count = 0
    for index, msg in enumerate(_log_messages(path)):
        count += 1
        decoded = receiver.accept(msg)
        if decoded is None:
            continue
        sig, name = decoded.signals, decoded.name
        info = db.info[name]
        sender = info.senders[0] if info.senders else "Bench"
        if name == "BenchSync":
            step = int(sig["Step"])
            if sig["SyncCommand"] == "Run":
                if step < last["Bench"]:  # the bench sends its steps in order, and logs them so
                    raise ConfigError(
                        f"{path}: BenchSync step {step} after step {last['Bench']} (frame "
                        f"{index}): the frames are not in the order they were recorded; the "
                        "log was shuffled or edited"
                    )
                last["Bench"] = step
        elif name == "ControllerDiag":
            step = codec.nearest_step(int(sig["DiagStep"]), last["Controller"], 16)
        elif "Step" in sig:
            step = codec.nearest_step(int(sig["Step"]), last["Bench"])
            if name in ("LoadCmd", "ThrustCmd", "RigFeedback"):
                last[sender] = max(last[sender], step) if sender == "Bench" else step
        else:
            step = last.get(sender, last["Bench"])
        yield Frame(index, step, sender, name, dict(sig), decoded.frame_id, bytes(msg.data))
    if count == 0:
        raise ConfigError(f"{path}: holds no frame; the run recorded nothing to decode")


def check_log_matches_summary(run_dir: Path) -> None:
    """The run's ``can.log`` is the one its ``summary.json`` counted: as many frames, as many
    of them accepted by the receiver (E2E CRC, alive counters) as during the run. A run that
    ended without counting (killed) is not checked.

    :raises ConfigError: one line with both counts: the log was cut, garbled or edited.
    """
    from bench.record.summary import read_summary

    try:
        counted = read_summary(Path(run_dir) / "summary.json").get("frames")
    except ConfigError:
        return  # the summary's own readers say what is wrong with it
    if not isinstance(counted, dict) or not isinstance(counted.get("dropped"), dict):
        return
    logged, bench = counted.get("logged"), counted["dropped"].get("bench")
    accepted = bench.get("accepted") if isinstance(bench, dict) else None
    if not isinstance(logged, int) or not isinstance(accepted, int):
        return
    path = Path(run_dir) / "can.log"
    total = sum(1 for _ in _log_messages(path))
    good = sum(1 for _ in frames(run_dir))
    if (total, good) != (logged, accepted):
        raise ConfigError(
            f"{path}: holds {total} frames, {good} of them valid; the run logged {logged}, "
            f"{accepted} valid (summary.json): the log was cut, garbled or edited"
        )


def decode_log(run_dir: Path) -> dict[str, dict[int, float]]:
    """column -> {step: value} from the run's CAN log (first valid frame of a step wins)."""
    db = codec.load()
    out: dict[str, dict[int, float]] = {col: {} for col in COLUMNS.values()}
    for frame in frames(run_dir):
        if frame.name not in MESSAGES or frame.step < 0:
            continue
        if frame.name == "BenchSync":
            continue
        for signal, value in frame.signals.items():
            col = COLUMNS.get((frame.name, signal))
            if col is not None:
                out[col].setdefault(frame.step, _numeric(db, frame.name, signal, value))
    return out


def load_series(run_dir: Path | str) -> dict[str, np.ndarray]:
    """The per-step series of the run in ``run_dir`` (see the module doc for the columns).

    :raises ConfigError: not a run folder, or its rig file is missing.
    """
    run_dir = Path(run_dir)
    scenario = run_scenario_of(run_dir)
    raw = decode_log(run_dir)
    steps_seen = [max(d) for d in raw.values() if d]
    n = (max(steps_seen) + 1) if steps_seen else 0
    series: dict[str, np.ndarray] = {"step": np.arange(n, dtype=float)}
    series["t_s"] = series["step"] * scenario.period_s
    series["reference_mm"] = np.array([scenario.reference_mm(t) for t in series["t_s"]])
    for col, values in raw.items():
        arr = np.full(n, np.nan)
        for step, value in values.items():
            if step < n:
                arr[step] = value
        series[col] = arr
    series["error_mm"] = series["position_mm"] - series["reference_mm"]
    area, groups, p_max = thrust_geometry(run_dir, scenario)
    mask = series["group_mask"]
    driven = np.array(
        [
            np.nan
            if not np.isfinite(m)
            else sum(c for i, c in enumerate(groups) if int(m) >> i & 1)
            for m in mask
        ]
    )
    series["thrust_kN"] = series["thrust_pressure_MPa"] * area * driven * 1e3
    all_groups = float(sum(groups))
    series["thrust_min_kN"] = np.zeros(n)
    series["thrust_max_kN"] = np.full(n, p_max * area * all_groups * 1e3)
    p = series["thrust_pressure_MPa"]
    sat = np.where(
        p <= PRESSURE_RESOLUTION_MPA / 2,
        1.0,
        np.where(p >= p_max - PRESSURE_RESOLUTION_MPA / 2, 2.0, 0.0),
    )
    series["saturation"] = np.where(np.isfinite(p), sat, np.nan)
    order = [*FIRST, *sorted(k for k in series if k not in FIRST)]
    return {k: series[k] for k in order}


def write_export(run_dir: Path | str, out: Path | str | None = None, fmt: str = "csv") -> Path:
    """Write the series of ``run_dir`` as CSV or Parquet, or its CAN log as MF4, BLF or ASC
    (:func:`bench.record.can_logs.write_bus_log`); returns the file written.

    :param out: the file (default: ``series.csv`` / ``series.parquet``, ``can.mf4`` ... in the
        run folder).
    :raises ConfigError: unknown format, not a run folder, a file that cannot be written.
    """
    if fmt not in FORMATS:
        raise ConfigError(f"--format {fmt!r} is not one of {', '.join(FORMATS)}")
    check_log_matches_summary(Path(run_dir))
    name = f"can.{fmt}" if fmt in LOG_FORMATS else f"series.{fmt}"
    path = Path(out) if out is not None else Path(run_dir) / name
    if path.is_dir():
        raise ConfigError(f"-o {path}: is a folder; give a file name")
    if fmt in LOG_FORMATS:
        return write_bus_log(Path(run_dir), _log_messages, path, fmt)
    series = load_series(run_dir)
    try:
        return _write(series, path, fmt)
    except OSError as err:  # a folder that is not there, a file, no permission, a full disk
        raise ConfigError(f"-o {path}: cannot write it: {err.strerror or err}") from err


def _write(series: dict[str, np.ndarray], path: Path, fmt: str) -> Path:
    if fmt == "parquet":
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError as err:
            raise ConfigError(
                "--format parquet needs pyarrow (pip install 'shield-hil[campaign]'); "
                "--format csv needs nothing"
            ) from err

        table = pa.table(
            {
                k: (v.astype(np.int64) if k == "step" else np.round(v, column_decimals(k)))
                for k, v in series.items()
            }
        )
        pq.write_table(table, path)
        return path
    digits = [column_decimals(k) for k in series]
    with path.open("w", newline="", encoding="utf-8") as file:
        writer = csv.writer(file)
        writer.writerow(series)
        columns = list(series.values())
        for i in range(len(series["step"])):
            writer.writerow(
                [
                    ""
                    if not np.isfinite(c[i])
                    else (str(int(c[i])) if j == 0 else repr(round(float(c[i]), digits[j])))
                    for j, c in enumerate(columns)
                ]
            )
    return path


#: decimals of a column computed from others (reference, error, thrust): below a nanometre,
#: a micronewton, a nanosecond, where only float noise lives
DERIVED_DECIMALS = 9


def column_decimals(column: str) -> int:
    """Decimals a column is exported with: a DBC signal's resolution (its scale: 0.005 mm of
    the encoder gives 3), else :data:`DERIVED_DECIMALS`. ``205.04000000000002`` is written
    ``205.04``."""
    from decimal import Decimal

    source = next((key for key, col in COLUMNS.items() if col == column), None)
    if source is None:
        return DERIVED_DECIMALS
    try:
        scale = float(codec.load().message(source[0]).get_signal_by_name(source[1]).scale)
    except (KeyError, AttributeError):
        return DERIVED_DECIMALS
    exponent = Decimal(repr(scale)).normalize().as_tuple().exponent
    return max(0, -int(exponent))


def add_cli(sub: argparse._SubParsersAction) -> None:
    """``bench export RUN [--format csv|parquet|mf4|blf|asc] [-o FILE]``."""
    p = sub.add_parser(
        "export",
        help="write a run's per-step series as CSV or Parquet, or its CAN log as MF4, BLF, ASC",
        description="Decode RUN's can.log with the project's codec and write one "
        "row per step: step, t_s, reference_mm, position_mm, error_mm, thrust_kN, "
        "thrust_pressure_MPa, pressures, the DUT's diagnostics, the emulator's "
        "truth. Or write every frame of can.log for the automotive tools: mf4 (ASAM MDF 4: the "
        "raw bus and its signals decoded with the DBC's units), blf or asc (Vector); a "
        "lockstep run's stamps are its simulated time.",
    )
    p.add_argument("run", type=Path, help="run folder")
    p.add_argument("--format", default="csv", choices=FORMATS, help="default csv")
    p.add_argument(
        "-o",
        "--out",
        type=Path,
        help="file (default: series.<format>, or can.<format> for a log, in the run)",
    )
    p.set_defaults(func=_do_export)


def _do_export(args: argparse.Namespace) -> int:
    path = write_export(args.run, args.out, args.format)
    print(f"export: {path}")
    return 0
