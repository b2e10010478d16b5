"""The fault-injecting bus on python-can's virtual bus: seeded, counted, caught by the E2E check."""

from __future__ import annotations

import uuid

import can
import pytest

from protocol import codec
from protocol.bus_faults import FaultInjectingBus, parse_bus_faults
from protocol.errors import ConfigError

CMD = {"ThrustEnable": 1, "Step": 0, "ThrustPressure": 10.0, "GroupMask": 1}


def _pair(table: dict, role: str = "controller", seed: int = 3):
    channel = f"faults_{uuid.uuid4().hex[:8]}"
    tx_bus = FaultInjectingBus(
        can.Bus(interface="virtual", channel=channel),
        parse_bus_faults(table, default_seed=seed),
        role,
    )
    rx_bus = can.Bus(interface="virtual", channel=channel)
    return tx_bus, rx_bus


def _send_and_collect(table: dict, n: int = 400, seed: int = 3) -> tuple[list[can.Message], dict]:
    tx_bus, rx_bus = _pair(table, seed=seed)
    tx = codec.Transmitter()
    try:
        for k in range(n):
            tx_bus.send(tx.message("ThrustCmd", {**CMD, "Step": k}))
        got = []
        while (msg := rx_bus.recv(0.2)) is not None:
            got.append(msg)
        return got, dict(tx_bus.counts)
    finally:
        tx_bus.shutdown()
        rx_bus.shutdown()


def test_drop_rate_is_seeded_and_counted() -> None:
    table = {"rule": [{"message": "ThrustCmd", "drop_rate": 0.05}]}
    got, counts = _send_and_collect(table)
    again, _ = _send_and_collect(table)
    assert len(got) == 400 - counts["dropped"]
    assert 5 <= counts["dropped"] <= 40
    assert [bytes(m.data) for m in got] == [bytes(m.data) for m in again]  # same seed, same faults
    other, _ = _send_and_collect(table, seed=4)
    assert [bytes(m.data) for m in other] != [bytes(m.data) for m in got]


def test_corrupted_and_duplicated_frames_are_caught_by_the_receiver() -> None:
    table = {"rule": [{"message": "*", "corrupt_rate": 0.1, "duplicate_rate": 0.1}]}
    got, counts = _send_and_collect(table)
    rx = codec.Receiver(names={"ThrustCmd"})
    accepted = [d for m in got if (d := rx.accept(m)) is not None]
    # a corrupted frame may also be duplicated: both copies fail the CRC
    assert (
        0 < counts["corrupted"] <= rx.stats.crc_errors <= counts["corrupted"] + counts["duplicated"]
    )
    assert rx.stats.counter_repeats > 0 and counts["duplicated"] > 0
    assert all(d.signals["ThrustPressure"] == 10.0 for d in accepted)


def test_reorder_swaps_neighbours_and_silence_stops_the_node() -> None:
    got, counts = _send_and_collect({"rule": [{"message": "ThrustCmd", "reorder_rate": 0.2}]})
    steps = [codec.load().decode(m.arbitration_id, m.data).signals["Step"] for m in got]
    assert sorted(steps) == list(range(400)) and steps != list(range(400))
    assert counts["reordered"] > 0
    got, counts = _send_and_collect({"node": [{"node": "controller", "silent_after_frames": 50}]})
    assert len(got) == 50 and counts["silenced"] == 350


def test_a_rule_acts_only_inside_its_window() -> None:
    got, counts = _send_and_collect(
        {
            "rule": [
                {"message": "ThrustCmd", "drop_rate": 1.0, "after_frames": 100, "until_frames": 149}
            ]
        }
    )
    assert counts["dropped"] == 50 and len(got) == 350


@pytest.mark.parametrize(
    ("table", "error", "match"),
    [
        (
            {"rule": [{"message": "ThrustCmd", "drop_rate": 1.5}]},
            ConfigError,
            r"drop_rate = 1.5 is outside \[0, 1\]",
        ),
        ({"rule": [{"message": "Thrust"}]}, ConfigError, "unknown message 'Thrust'"),
        ({"rule": [{"mesage": "ThrustCmd"}]}, ConfigError, "faults.bus.rule.mesage: unknown key"),
        ({"node": [{"node": "pump"}]}, ConfigError, "'pump' is not one of"),
        ({"rules": []}, ConfigError, "faults.bus.rules: unknown key"),
    ],
)
def test_bad_fault_tables_name_the_key(table, error, match) -> None:
    with pytest.raises(error, match=match):
        parse_bus_faults(table)
