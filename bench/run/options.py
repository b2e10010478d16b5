"""The ``bench run`` options: :class:`RunOptions`, checked when made (one ConfigError line)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from controller.cli import LAW_NAMES
from protocol import bus as bus_mod
from protocol.errors import ConfigError
from protocol.node import check_every

CONTROLLERS = LAW_NAMES  # the controller's built-in law names
MODES = ("lockstep", "realtime")
RIGS = ("emulated", "external")
#: Most steps one run may take (``--max-steps``): a day of simulated time at the default period
#: of 80 ms. A scenario beyond it is refused before anything runs (docs/scenarios.md "Limits").
MAX_STEPS = 1_080_000
MAX_STEPS_LIMIT = 2**32  # what --max-steps itself accepts


@dataclass(frozen=True)
class RunOptions:
    """How to run a scenario (the ``bench run`` options)."""

    controller: str = "lugre"
    rig: str = "emulated"
    bus: str = "virtual"
    mode: str = "lockstep"
    out: Path | None = None
    seed: int = 0
    arm: bool = False
    record_rrd: bool = True
    peer_timeout_s: float = 10.0
    startup_timeout_s: float = 60.0
    command_latency_s: float = 0.0
    diag_every: int = 1  # RigTruth/ControllerDiag when k % N == 0; lockstep heartbeats every N
    progress: bool = False
    overwrite: bool = False
    #: lockstep on ``virtual`` with the nodes in threads instead of the synchronous switchboard
    #: (what the in-process bus did before it; the baseline of benchmarks/bench_run.py)
    node_threads: bool = False
    max_steps: int = MAX_STEPS

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ConfigError(f"--mode {self.mode!r} is not one of {list(MODES)}")
        if self.rig not in RIGS:
            raise ConfigError(f"--rig {self.rig!r} is not one of {list(RIGS)}")
        if self.controller not in (*CONTROLLERS, "external") and ":" not in self.controller:
            raise ConfigError(
                f"--controller {self.controller!r} is not one of "
                f"{[*CONTROLLERS, 'external']} or module:Class"
            )
        for name in ("peer_timeout_s", "startup_timeout_s"):
            value = getattr(self, name)
            if (
                isinstance(value, bool)
                or not isinstance(value, int | float)
                or not math.isfinite(value)
                or not 0 < value <= 3600
            ):
                raise ConfigError(
                    f"--{name.replace('_', '-')} {value!r}: expected seconds in (0, 3600]"
                )
        if not (math.isfinite(self.command_latency_s) and 0 <= self.command_latency_s <= 10):
            raise ConfigError(
                f"--latency-s {self.command_latency_s!r}: expected seconds in [0, 10]"
            )
        check_every("--diag-every", self.diag_every)
        if (
            isinstance(self.max_steps, bool)
            or not isinstance(self.max_steps, int)
            or not 1 <= self.max_steps <= MAX_STEPS_LIMIT
        ):
            raise ConfigError(
                f"--max-steps {self.max_steps!r}: expected an integer in [1, {MAX_STEPS_LIMIT}]"
            )
        if bus_mod.parse_bus_spec(self.bus).interface == "virtual":
            outside = [
                f"--{name} external"
                for name in ("controller", "rig")
                if getattr(self, name) == "external"
            ]
            if outside:
                raise ConfigError(
                    f"{' and '.join(outside)} on --bus {self.bus}: nothing outside this process "
                    "can join a virtual bus; use --bus zenoh:<channel> (or a real interface)"
                )
        if bus_mod.is_real_interface(self.bus) and not self.arm:  # also rejects a bad spec
            raise ConfigError(
                f"--bus {self.bus} is a real CAN interface: nothing is sent to it without --arm "
                "(pass --arm once the rig is ready; in pytest, --hil-arm)"
            )

    def check_steps(self, steps: int, period_s: float) -> None:
        """:raises ConfigError: a scenario of more than :attr:`max_steps` steps (one line)."""
        if steps > self.max_steps:
            raise ConfigError(
                f"the scenario takes {steps} steps (duration_s / period_s, period {period_s:g} s): "
                f"more than --max-steps {self.max_steps} (default {MAX_STEPS}, a day at 80 ms); "
                "shorten it, or pass --max-steps to run it anyway"
            )
