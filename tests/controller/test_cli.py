"""``python -m controller`` / ``controller.cli.main``: options, errors, a run on a virtual bus."""

from __future__ import annotations

import subprocess
import sys
import threading
import uuid

import can
import pytest

from controller.cli import main
from tests.controller.test_node import Peer


@pytest.mark.parametrize(
    ("argv", "text"),
    [
        (["--law", "nope"], "expected one of"),
        (["--rig", "no-such-rig"], "--datasheet 'no-such-rig' is neither a shipped datasheet"),
        (["--datasheet", "/no/such.toml"], "--datasheet '/no/such.toml' is neither a shipped"),
        (["--law", "no_such_mod:Law"], "cannot import"),
        (["--bus", "udp_multicast"], "not allowed"),
    ],
)
def test_bad_options_exit_2_with_a_clear_message(argv, text, capsys) -> None:
    assert main(argv) == 2
    assert text in capsys.readouterr().err


def test_help_runs_as_a_module() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "controller", "--help"], capture_output=True, text=True, check=True
    )
    assert "--law" in out.stdout and "module:Class" in out.stdout


@pytest.mark.parametrize("law", ["lugre", "tests.controller.user_law_example:FeedForwardPI"])
def test_main_runs_on_a_virtual_bus_until_the_bench_stops_it(law: str) -> None:
    channel = f"ctl_cli_{uuid.uuid4().hex[:8]}"
    peer_bus = can.Bus(interface="virtual", channel=channel)
    peer = Peer()
    codes: list[int] = []
    stop = threading.Event()
    thread = threading.Thread(
        target=lambda: codes.append(
            main(
                ["--law", law, "--rig", "lab", "--bus", f"virtual:{channel}", "--exit-on-stop"],
                stop_event=stop,
            )
        )
    )
    thread.start()
    try:
        heartbeat = None
        while heartbeat is None:  # the node announces itself before any sync
            msg = peer_bus.recv(timeout=10.0)
            assert msg is not None
            d = peer.rx.accept(msg)
            heartbeat = d if d is not None and d.name == "Heartbeat_Controller" else None
        peer_bus.send(peer.setpoint())
        peer_bus.send(peer.sync(0))
        peer_bus.send(peer.feedback(0, 199.5))
        cmd = None
        while cmd is None:
            msg = peer_bus.recv(timeout=10.0)
            assert msg is not None, "no ThrustCmd"
            d = peer.rx.accept(msg)
            cmd = d if d is not None and d.name == "ThrustCmd" else None
        assert cmd.signals["ThrustEnable"] == 1 and cmd.signals["ThrustPressure"] > 0
        peer_bus.send(peer.sync(1, command="Stop"))
        thread.join(timeout=10.0)
        assert codes == [0]
    finally:
        stop.set()
        thread.join(timeout=10.0)
        peer_bus.shutdown()
