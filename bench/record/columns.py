"""Values by step, kept in flat arrays sized for the run: a long run's memory does not grow.

A run keeps, per step, what the bench measured (the encoder, the command, the latency...), to
judge it at the end. Kept in dictionaries, every step added about 1.7 kB (an int key and a float
object per entry, a dozen series): a 30-minute realtime run grew the bench by 40 MiB.
:class:`StepColumn` keeps the same mapping (step -> value, a lost frame leaves a hole) in a
``array('d')`` of float64, NaN for "no value", allocated for the run's steps at the start and
doubled if a run goes past them; :class:`StepRecords` does the same for a fixed-width tuple
(the controller's command). Both are :class:`collections.abc.MutableMapping`, so the code that
reads a run sees no difference; :meth:`StepColumn.array` gives the numpy column for steps 0..n.

A value of NaN is "no value" (a series writes NaN where a frame was lost). A negative step (the
16-bit step of a frame from before the run's first step, read nearest step 0) is not kept: it is
set without effect and never found, as no step of the run is negative.
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Iterator, MutableMapping

import numpy as np

_NAN = math.nan


def _nans(n: int) -> array[float]:
    return array("d", [_NAN]) * n


class StepColumn(MutableMapping[int, float]):
    """step -> float, in a float64 array of the run's length (see the module docstring)."""

    __slots__ = ("_values",)

    def __init__(self, steps: int = 0) -> None:
        self._values = _nans(max(int(steps), 0) + 1)

    def __setitem__(self, step: int, value: float) -> None:
        if step < 0:
            return  # not a step of the run (see the module docstring)
        values = self._values
        if step >= len(values):
            values.extend(_nans(max(step + 1, 2 * len(values)) - len(values)))
        values[step] = value

    def __getitem__(self, step: int) -> float:
        values = self._values
        if 0 <= step < len(values):
            value = values[step]
            if value == value:  # not NaN
                return value
        raise KeyError(step)

    def __delitem__(self, step: int) -> None:
        self[step]  # KeyError when absent
        self._values[step] = _NAN

    def __contains__(self, step: object) -> bool:
        values = self._values
        if not isinstance(step, int) or not 0 <= step < len(values):
            return False
        value = values[step]
        return value == value

    def __iter__(self) -> Iterator[int]:
        return (k for k, v in enumerate(self._values) if v == v)

    def __len__(self) -> int:
        return int(np.count_nonzero(~np.isnan(self._view())))

    def _view(self) -> np.ndarray:
        return np.frombuffer(self._values, dtype=np.float64) if self._values else np.empty(0)

    def array(self, steps: int) -> np.ndarray:
        """The values at steps 0..``steps`` (a copy), NaN where there is none."""
        n = max(steps, -1) + 1
        out = np.full(n, np.nan)
        view = self._view()[:n]
        out[: len(view)] = view
        return out


class StepRecords(MutableMapping[int, tuple[float, ...]]):
    """step -> a tuple of ``width`` floats (one :class:`StepColumn` per field)."""

    __slots__ = ("_fields",)

    def __init__(self, width: int, steps: int = 0) -> None:
        self._fields = tuple(StepColumn(steps) for _ in range(width))

    def __setitem__(self, step: int, value: tuple[float, ...]) -> None:
        if len(value) != len(self._fields):
            raise ValueError(f"expected {len(self._fields)} fields, got {len(value)}")
        for column, field_value in zip(self._fields, value, strict=True):
            column[step] = field_value

    def __getitem__(self, step: int) -> tuple[float, ...]:
        first = self._fields[0][step]  # KeyError when absent
        return (first, *(column._values[step] for column in self._fields[1:]))

    def __delitem__(self, step: int) -> None:
        for column in self._fields:
            column.pop(step, None)

    def __contains__(self, step: object) -> bool:
        return step in self._fields[0]

    def __iter__(self) -> Iterator[int]:
        return iter(self._fields[0])

    def __len__(self) -> int:
        return len(self._fields[0])
