"""The bus factory: spec parsing, interface checks, and arming of real interfaces."""

from __future__ import annotations

from collections.abc import Iterator

import can
import can.interfaces
import can.util
import pytest
from hypothesis import given
from hypothesis import strategies as st

from protocol.bus import BusSpec, ReceiveOnlyBus, is_real_interface, open_bus, parse_bus_spec
from protocol.errors import ConfigError, NotArmedError
from protocol.zenoh_bus import ZenohBus


@pytest.mark.parametrize(
    "text, interface, channel, options",
    [
        ("virtual", "virtual", "shield_hil", ()),
        ("virtual:rig1", "virtual", "rig1", ()),
        ("zenoh", "zenoh", "shield_hil", ()),
        (
            "zenoh:rig1?connect=tcp/127.0.0.1:7458&listen=auto",
            "zenoh",
            "rig1",
            (("connect", "tcp/127.0.0.1:7458"), ("listen", "auto")),
        ),
        (
            "zenoh?connect=tcp/[::1]:7458,tcp/127.0.0.1:7459",
            "zenoh",
            "shield_hil",
            (("connect", "tcp/[::1]:7458,tcp/127.0.0.1:7459"),),
        ),
        ("socketcan:can0?bitrate=500000", "socketcan", "can0", (("bitrate", "500000"),)),
        ("pcan:PCAN_USBBUS1", "pcan", "PCAN_USBBUS1", ()),
        ("slcan:/dev/ttyUSB0@115200", "slcan", "/dev/ttyUSB0@115200", ()),
        ("kvaser", "kvaser", None, ()),
    ],
)
def test_parse_and_round_trip(
    text: str, interface: str, channel: str | None, options: tuple[tuple[str, str], ...]
) -> None:
    spec = parse_bus_spec(text)
    assert spec == BusSpec(interface, channel, options)
    assert parse_bus_spec(str(spec)) == spec


@given(
    interface=st.sampled_from(["virtual", "zenoh", "socketcan", "pcan"]),
    channel=st.none() | st.from_regex(r"[A-Za-z0-9_./@-]{1,12}", fullmatch=True),
    options=st.dictionaries(
        st.from_regex(r"[a-z_][a-z0-9_]{0,8}", fullmatch=True), st.text(max_size=12), max_size=3
    ),
)
def test_round_trip_property(interface: str, channel: str | None, options: dict[str, str]) -> None:
    if channel is None and interface in ("virtual", "zenoh"):
        channel = "shield_hil"
    spec = BusSpec(interface, channel, tuple(options.items()))
    assert parse_bus_spec(str(spec)) == spec


def test_options_are_cast_like_the_python_can_cli() -> None:
    spec = parse_bus_spec("socketcan:can0?bitrate=500000&fd=true&name=x")
    assert spec.kwargs == {"bitrate": 500000, "fd": True, "name": "x"}


@pytest.mark.parametrize(
    "text", ["", "  ", "zenoh:", "zenoh:x?=1", "zenoh:x?a=1&a=2", "zenoh:x?1a=2", "zenoh:x?novalue"]
)
def test_bad_specs(text: str) -> None:
    with pytest.raises(ConfigError):
        parse_bus_spec(text)


def test_unknown_interface_lists_valid_ones() -> None:
    with pytest.raises(ConfigError, match="unknown interface 'nosuchcan'") as info:
        open_bus("nosuchcan:0")
    for name in ("virtual", "zenoh", "socketcan", "pcan"):
        assert f"'{name}'" in str(info.value)


def test_udp_multicast_is_forbidden() -> None:
    with pytest.raises(ConfigError, match="multicast"):
        open_bus("udp_multicast:239.0.0.1")


def test_is_real_interface() -> None:
    assert not is_real_interface("virtual:x")
    assert not is_real_interface("zenoh:rig1?connect=tcp/127.0.0.1:1")
    assert is_real_interface("socketcan:can0")
    assert is_real_interface(parse_bus_spec("pcan:PCAN_USBBUS1"))


def test_virtual_bus_sends_without_arming() -> None:
    with open_bus("virtual:factory_v", role="rig") as a, open_bus("virtual:factory_v") as b:
        a.send(can.Message(arbitration_id=0x10, is_extended_id=False))
        msg = b.recv(5)
        assert msg is not None and msg.arbitration_id == 0x10


def test_zenoh_spec_opens_a_zenoh_bus(endpoint: str) -> None:
    with open_bus(f"zenoh:fz?connect={endpoint}", receive_own_messages=True) as bus:
        assert isinstance(bus, ZenohBus)
        assert bus.channel_name == "fz"
        bus.send(can.Message(arbitration_id=0x7, is_extended_id=False))
        echo = bus.recv(5)
        assert echo is not None and echo.arbitration_id == 0x7 and not echo.is_rx


def test_zenoh_spec_keeps_the_loopback_policy() -> None:
    with pytest.raises(ConfigError, match="allow_remote"):
        open_bus("zenoh:x?connect=tcp/192.0.2.1:7458")


@pytest.fixture
def hardware_like_interface(monkeypatch: pytest.MonkeyPatch) -> Iterator[str]:
    """Register python-can's virtual bus under a new interface name, as a plug-in would.

    The factory knows nothing of this name, so it must treat it like any real interface; the
    arming decision under test is the factory's own.
    """
    name = "test_hw_loop"
    backends = dict(can.interfaces.BACKENDS, **{name: ("can.interfaces.virtual", "VirtualBus")})
    valid = frozenset(backends)
    monkeypatch.setattr(can.interfaces, "BACKENDS", backends)
    monkeypatch.setattr("can.interface.BACKENDS", backends)
    monkeypatch.setattr(can.interfaces, "VALID_INTERFACES", valid)
    monkeypatch.setattr(can.util, "VALID_INTERFACES", valid)
    yield name


def test_real_interface_without_arm_refuses_to_send(hardware_like_interface: str) -> None:
    spec = f"{hardware_like_interface}:hw0"
    assert is_real_interface(spec)
    with open_bus(spec, role="controller") as unarmed, open_bus(spec, arm=True) as armed:
        assert isinstance(unarmed, ReceiveOnlyBus)
        assert not isinstance(armed, ReceiveOnlyBus)
        with pytest.raises(NotArmedError, match=r"--arm.*--hil-arm") as info:
            unarmed.send(can.Message(arbitration_id=0x20, is_extended_id=False))
        assert "controller" in str(info.value) and spec in str(info.value)
        with pytest.raises(NotArmedError):
            unarmed.send_periodic(can.Message(arbitration_id=0x20), period=0.01)
        # Nothing left the unarmed bus, and receiving still works.
        armed.send(can.Message(arbitration_id=0x21, is_extended_id=False))
        msg = unarmed.recv(5)
        assert msg is not None and msg.arbitration_id == 0x21
        assert armed.recv(0) is None


def test_unarmed_bus_applies_filters(hardware_like_interface: str) -> None:
    spec = f"{hardware_like_interface}:hw1"
    with open_bus(spec) as unarmed, open_bus(spec, arm=True) as armed:
        unarmed.set_filters([{"can_id": 0x30, "can_mask": 0x7FF, "extended": False}])
        for arb_id in (0x31, 0x30):
            armed.send(can.Message(arbitration_id=arb_id, is_extended_id=False))
        msg = unarmed.recv(5)
        assert msg is not None and msg.arbitration_id == 0x30
