"""The per-step columns a run keeps: a dictionary's behaviour, a flat array's memory."""

from __future__ import annotations

import math
import random
import tracemalloc

import numpy as np
import pytest

from bench.record.columns import StepColumn, StepRecords
from bench.run.evidence import Evidence


def test_a_column_behaves_as_a_dictionary_of_steps() -> None:
    rng = random.Random(7)
    column, mirror = StepColumn(50), {}
    for _ in range(2000):
        k = rng.randrange(0, 140)  # past the 51 steps it was sized for: it grows
        if rng.random() < 0.2:
            assert column.pop(k, None) == mirror.pop(k, None)
        else:
            v = rng.uniform(-1e3, 1e3)
            column[k] = v
            mirror[k] = v
        assert (k in column) == (k in mirror)
    assert dict(column.items()) == mirror
    assert len(column) == len(mirror)
    assert sorted(column) == sorted(mirror)
    absent = next(k for k in range(140) if k not in mirror)
    with pytest.raises(KeyError):
        column[absent]
    assert column.get(absent) is None
    assert column.setdefault(absent, 2.5) == 2.5 and column.setdefault(absent, 9.0) == 2.5


def test_a_negative_step_is_never_kept_and_nan_is_no_value() -> None:
    column = StepColumn(10)
    column[-1] = 4.0  # the 16-bit step of a frame from before step 0
    assert -1 not in column and len(column) == 0
    column[3] = math.nan
    assert 3 not in column
    column[2] = 1.5
    got = column.array(5)
    assert got.shape == (6,) and got[2] == 1.5 and np.isnan(np.delete(got, 2)).all()
    assert column.array(20)[2] == 1.5 and len(column.array(20)) == 21


def test_records_keep_tuples_by_step() -> None:
    records = StepRecords(3, 4)
    records[2] = (1.0, 12.5, 7.0)
    records[9] = (0.0, 0.0, 3.0)
    assert records[2] == (1.0, 12.5, 7.0) and 9 in records and 3 not in records
    assert dict(records.items()) == {2: (1.0, 12.5, 7.0), 9: (0.0, 0.0, 3.0)}
    with pytest.raises(ValueError, match="expected 3 fields, got 2"):
        records[1] = (1.0, 2.0)


def test_a_run_sized_column_allocates_nothing_per_step() -> None:
    """What a long run keeps does not grow with its steps: the values are written into the array
    allocated at the start (a dictionary allocated about 100 bytes an entry)."""
    steps = 20_000
    column = StepColumn(steps)
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        for k in range(steps + 1):
            column[k] = k * 0.5
        grown = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    assert grown < 4096, f"{grown} bytes allocated for {steps} values"
    assert column[steps] == steps * 0.5


def test_the_evidence_keeps_its_steps_in_run_sized_columns() -> None:
    ev = Evidence(steps=100)
    assert isinstance(ev.data.position_mm, StepColumn)
    assert isinstance(ev.thrust_at, StepColumn) and isinstance(ev.sync_sent, StepColumn)
    ev.sync_sent.setdefault(4, 0.0)
    ev.sync_sent.setdefault(5, 1.0)
    assert ev.sync_fate(4) is False and ev.sync_fate(5) is True and ev.sync_fate(6) is None
