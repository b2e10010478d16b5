"""The ``bench run`` options: :class:`RunOptions`, checked when made (one ConfigError line), and
the realtime profile a run asks for (:func:`realtime_profile`: ``--rt``/``--cpus`` or the
scenario's ``[realtime]`` table)."""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from controller.cli import LAW_NAMES
from protocol import bus as bus_mod
from protocol import realtime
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
    #: ``--rt``: the bench and its nodes under SCHED_FIFO (:mod:`protocol.realtime`); ``--cpus``
    rt: bool = False
    cpus: tuple[int, ...] = ()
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
        realtime.check_cpus(self.cpus)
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


def realtime_profile(scenario: Any, options: RunOptions) -> realtime.RealtimeProfile | None:
    """The bench's profile (the nodes get theirs by role, :meth:`RealtimeProfile.for_role`):
    ``--rt`` or the scenario's ``[realtime] rt = true``, on ``--cpus`` or the scenario's cores.

    :raises ConfigError: ``--rt`` in lockstep (a run that computes as fast as it can would
    starve the machine at a real-time priority), or the privilege is missing (one line naming
    what, and how to grant it)."""
    rt = options.rt or bool(getattr(scenario, "rt", False))
    cpus = options.cpus or tuple(getattr(scenario, "rt_cpus", ()))
    if not rt:
        if cpus:
            raise ConfigError("--cpus is part of the realtime profile: give --rt with it")
        return None
    if options.mode != "realtime":
        raise ConfigError(
            "--rt is for --mode realtime: a lockstep run computes as fast as it can, and "
            "under a real-time priority it would starve every other process of the machine"
        )
    realtime.check(realtime.BENCH_PRIORITY)
    return realtime.RealtimeProfile(realtime.BENCH_PRIORITY, realtime.check_cpus(cpus))


def add_realtime_arguments(parser: argparse.ArgumentParser) -> None:
    """``bench run --rt`` and ``--cpus``."""
    parser.add_argument(
        "--rt",
        action="store_true",
        help="realtime mode under a real-time policy: the bench's clock at SCHED_FIFO "
        f"{realtime.BENCH_PRIORITY}, the rig at {realtime.RIG_PRIORITY}, the controller at "
        f"{realtime.CONTROLLER_PRIORITY}, memory locked, the garbage collector only between "
        "steps; without the privilege one line and exit 2 (docs/hil.md 'Running against the "
        "real rig')",
    )
    parser.add_argument(
        "--cpus",
        type=realtime.cpus_type,
        default=(),
        metavar="LIST",
        help="run the bench and its nodes on these cores, e.g. 1 or 0-1 (default: every core)",
    )
