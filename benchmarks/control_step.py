"""Cost of one control step of each law, and its share of the 80 ms period.

    python benchmarks/control_step.py [--rig lab] [--steps 750] [--repeat 7]

Method: the in-process lab plant (``rig_emulator.plant``) is run once in closed loop with each law
on the paper's experiment 1 to record the measurement sequence; the benchmark then replays that
sequence through the law alone (``law.step``: the pure control law), through the whole
``ControlLoop.step`` (velocity estimator + trajectory + law + force-to-pressure), and through
``ControllerNode.on_frame`` (decode RigFeedback, control step, encode ThrustCmd and the six
ControllerDiag frames). Each figure is the median over ``--repeat`` passes of the mean per step.
A bare proportional law (u = K e, clamped) is measured the same way as the baseline; the ratios
are quoted against it. The plant is not timed.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from controller.api import Command, Measurement, PlantSpec, Reference
from controller.config import load_config
from controller.loop import ControlLoop
from controller.node import ControllerNode
from controller.registry import build_loop
from protocol import codec
from rig_emulator import plant as rig_plant
from rig_emulator.params import load_rig

LAWS = ("lugre", "lugre-tuned", "baseline", "pid")


class BareProportional:
    """The trivial baseline: u = K (x_d - x), clamped. No state."""

    name = "bare-P"

    def __init__(self, plant: PlantSpec, gain: float = 5e7) -> None:
        self.plant, self.gain = plant, gain

    @classmethod
    def from_config(cls, plant: PlantSpec, gains: dict[str, Any]) -> BareProportional:
        return cls(plant)

    def initial_state(self, measurement: Measurement, reference: Reference) -> None:
        return None

    def step(
        self, state: None, measurement: Measurement, reference: Reference
    ) -> tuple[None, Command]:
        u, _ = self.plant.clamp(self.gain * (reference.x_d_m - measurement.position_m))
        return None, Command(u)


def _loop(law: str, cfg: Any) -> ControlLoop:
    if law == "bare-P":
        base = build_loop("pid", cfg)
        return ControlLoop(
            BareProportional(cfg.plant_spec()),
            base.estimator,
            base.plant,
            cfg.thrust_area_m2,
            cfg.trajectory,
        )
    return build_loop(law, cfg)


def record(law: str, rig: str, steps: int) -> list[tuple[float, float]]:
    """(t, encoder position) of a closed-loop run of experiment 1 with ``law``."""
    cfg, rp = load_config(rig), load_rig(rig)
    loop = _loop(law, cfg)
    st = rig_plant.initial_state(rp, 0.1995)
    ls = loop.start(0.0, 0.205, 1e-3)
    out = []
    for k in range(steps):
        t = k * cfg.period_s
        x = round(st.position_m / rp.encoder_resolution_m) * rp.encoder_resolution_m
        ls, o = loop.step(ls, t, x)
        out.append((t, x))
        st = rig_plant.advance(
            rp,
            st,
            thrust_pressure_setpoint_Pa=o.pressure_Pa,
            load_force_N=300e3,
            group_mask=cfg.group_mask,
            dt_s=cfg.period_s,
        )
    return out


def time_law(loop: ControlLoop, samples: list[tuple[float, float]]) -> float:
    """Mean seconds per ``law.step`` on the recorded sequence (states carried along)."""
    ls = loop.start(0.0, 0.205, 1e-3)
    inputs = []
    for t, x in samples:  # precompute the law's inputs outside the timed region
        ls, out = loop.step(ls, t, x)
        inputs.append((out.measurement, out.reference))
    law = loop.law
    state = law.initial_state(*inputs[0])
    t0 = time.perf_counter_ns()
    for m, r in inputs:
        state, _ = law.step(state, m, r)
    return (time.perf_counter_ns() - t0) * 1e-9 / len(inputs)


def time_loop(loop: ControlLoop, samples: list[tuple[float, float]]) -> float:
    ls = loop.start(0.0, 0.205, 1e-3)
    t0 = time.perf_counter_ns()
    for t, x in samples:
        ls, _ = loop.step(ls, t, x)
    return (time.perf_counter_ns() - t0) * 1e-9 / len(samples)


def time_node(loop: ControlLoop, cfg: Any, samples: list[tuple[float, float]]) -> float:
    node = ControllerNode(loop, cfg.group_mask, period_s=cfg.period_s)
    tx = codec.Transmitter()
    node.on_frame(
        tx.message(
            "OperatorSetpoint", {"RunRequest": 1, "DesiredSpeed": 1.0, "StartPosition": 205.0}
        ),
        0.0,
    )
    frames = []
    for k, (_, x) in enumerate(samples):
        frames.append(
            (
                k,
                tx.message(
                    "BenchSync",
                    {
                        "RunMode": "Lockstep",
                        "SyncCommand": "Run",
                        "Step": k,
                        "Period": cfg.period_s * 1e3,
                    },
                ),
                tx.message(
                    "RigFeedback",
                    {
                        "RigState": "Running",
                        "Step": codec.step16(k),
                        "EncoderPosition": x * 1e3,
                        "EndStopRetracted": 0,
                        "EndStopExtended": 0,
                        "ThrustActive": 1,
                    },
                ),
            )
        )
    total = 0
    for k, sync, fb in frames:
        node.on_frame(sync, k * cfg.period_s)  # the heartbeat, not timed
        t0 = time.perf_counter_ns()
        sent = node.on_frame(fb, k * cfg.period_s)
        total += time.perf_counter_ns() - t0
        assert len(sent) == 7, f"expected ThrustCmd + 6 diagnostics, got {len(sent)}"
    return total * 1e-9 / len(frames)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rig", default="lab")
    ap.add_argument("--steps", type=int, default=750)
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args(argv)
    cfg = load_config(args.rig)
    period_us = cfg.period_s * 1e6
    rows = []
    for law in ("bare-P", *LAWS):
        samples = record(law, args.rig, args.steps)
        loop = _loop(law, cfg)
        law_us = statistics.median(time_law(loop, samples) for _ in range(args.repeat)) * 1e6
        loop_us = (
            statistics.median(time_loop(_loop(law, cfg), samples) for _ in range(args.repeat)) * 1e6
        )
        node_us = (
            statistics.median(time_node(_loop(law, cfg), cfg, samples) for _ in range(args.repeat))
            * 1e6
        )
        rows.append((law, law_us, loop_us, node_us))
    base_law, base_loop, base_node = rows[0][1:]
    print(
        f"control step on the {args.rig} rig, {args.steps} steps of experiment 1, "
        f"median of {args.repeat}; period {cfg.period_s * 1e3:g} ms"
    )
    print(
        f"{'law':12s} {'law.step':>10s} {'x bare':>7s} {'loop.step':>10s} {'x bare':>7s} "
        f"{'node frame':>11s} {'x bare':>7s} {'share of T':>11s}"
    )
    for law, law_us, loop_us, node_us in rows:
        print(
            f"{law:12s} {law_us:8.1f} us {law_us / base_law:6.1f}x {loop_us:8.1f} us "
            f"{loop_us / base_loop:6.1f}x {node_us:9.1f} us {node_us / base_node:6.1f}x "
            f"{node_us / period_us * 100:9.3f} %"
        )
    worst = max(r[3] for r in rows)
    print(
        f"worst node step {worst:.1f} us = {worst / period_us * 100:.3f} % of the "
        f"{cfg.period_s * 1e3:g} ms period"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
