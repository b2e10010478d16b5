"""The run's bus: a channel of its own unless the user names one."""

from __future__ import annotations

import pytest

from bench.record.folder import new_run_id, resolve_bus


@pytest.mark.parametrize("spec", ["virtual", "zenoh", "zenoh?open_timeout_s=5"])
def test_a_bus_without_a_channel_gets_one_unique_to_the_run(spec: str) -> None:
    first, second = resolve_bus(spec, new_run_id()), resolve_bus(spec, new_run_id())
    assert first != second
    assert first.split("?")[0].split(":")[1].startswith("run_")
    assert "shield_hil" not in first


@pytest.mark.parametrize(
    ("spec", "expected"), [("zenoh:exp1", "zenoh:exp1"), ("virtual:a", "virtual:a")]
)
def test_a_named_channel_is_kept(spec: str, expected: str) -> None:
    assert resolve_bus(spec, new_run_id()) == expected
