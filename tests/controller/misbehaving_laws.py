"""User laws that misbehave on purpose, each after a few good steps (``--law <this>:Class``).

Every one of them must end as a recorded DUT fault; none may take the node or the bench down.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Mapping
from typing import Any

from controller.api import Command, Measurement, PlantSpec, Reference

GOOD_STEPS = 3


class _Base:
    name = "misbehaving"

    def __init__(self, plant: PlantSpec) -> None:
        self.plant = plant

    @classmethod
    def from_config(cls, plant: PlantSpec, gains: Mapping[str, Any]) -> _Base:
        return cls(plant)

    def initial_state(self, measurement: Measurement, reference: Reference) -> int:
        return 0

    def step(
        self, state: int, measurement: Measurement, reference: Reference
    ) -> tuple[int, Command]:
        if state >= GOOD_STEPS:
            return state + 1, self.misbehave()
        return state + 1, Command(0.3 * self.plant.thrust_max_N)

    def misbehave(self) -> Any:
        raise NotImplementedError


class Raises(_Base):
    def misbehave(self) -> Any:
        raise ZeroDivisionError("the user's law divided by zero")


class ReturnsNaN(_Base):
    def misbehave(self) -> Any:
        return Command(math.nan)


class ReturnsInf(_Base):
    def misbehave(self) -> Any:
        return Command(-math.inf)


class ReturnsHuge(_Base):
    def misbehave(self) -> Any:
        return Command(1e30)


class ReturnsGarbage(_Base):
    def misbehave(self) -> Any:
        return "full thrust, please"


class Sleeps(_Base):
    def misbehave(self) -> Any:
        time.sleep(1.0)
        return Command(0.3 * self.plant.thrust_max_N)


class Spins(_Base):
    def misbehave(self) -> Any:
        while True:
            pass


class Exits(_Base):
    def misbehave(self) -> Any:
        os._exit(3)


class Prints(_Base):
    """Harmless: what a law prints must not break its pipe to the node."""

    def misbehave(self) -> Any:
        print("hello from the user's law", flush=True)
        return Command(0.3 * self.plant.thrust_max_N)


class FailsToStart(_Base):
    @classmethod
    def from_config(cls, plant: PlantSpec, gains: Mapping[str, Any]) -> _Base:
        os._exit(4)


class EatsMemory(_Base):
    """Asks for 64 GiB at once: the law host's memory bound refuses it (MemoryError)."""

    def misbehave(self) -> Any:
        return Command(float(len(bytearray(64 << 30))))
