"""The project's one exception tree.

Every error the bench, the rig emulator, the controller and the protocol raise on purpose is a
:class:`HilError`. Messages name the bad value and the valid range or choices.
"""

from __future__ import annotations


class HilError(Exception):
    """Root of every error this project raises on purpose."""


class ConfigError(HilError, ValueError):
    """A parameter file, scenario, option or argument is invalid (names the key and valid range).

    Its text is always one line: a line break that came with a bad key or value is escaped.
    """

    def __str__(self) -> str:
        text = super().__str__()
        return "".join(c if c.isprintable() or c == " " else repr(c)[1:-1] for c in text)


class ScenarioError(ConfigError):
    """A scenario file or value is invalid; the message names the key and its line."""


class LawError(HilError):
    """A user's control law failed while running (raised, bad value, its host died)."""


class LawOverrunError(LawError):
    """A user's control law took longer than its compute budget for one step."""

    node_reason = "ComputeOverrun"  # the Heartbeat_Controller Reason the node latches


class ProtocolError(HilError):
    """A frame could not be encoded or decoded with the project's DBC."""


class EncodeError(ProtocolError, ValueError):
    """A physical value is missing, of the wrong kind or outside the DBC range."""


class DecodeError(ProtocolError):
    """A received frame is malformed (wrong length, bad multiplexer, out-of-range value)."""


class UnknownFrameError(DecodeError, KeyError):
    """A frame id or message name that the DBC does not define."""

    def __str__(self) -> str:  # KeyError quotes its argument; keep the sentence readable
        return str(self.args[0]) if self.args else ""


class E2EError(DecodeError):
    """A protected frame failed its CRC or alive-counter check."""


class BusError(HilError):
    """A bus could not be opened, or it failed while in use."""


class NotArmedError(BusError, PermissionError):
    """Sending on a real CAN interface was requested without arming."""


class PeerLostError(BusError):
    """A node on the bus stopped answering (dead process, lost heartbeat, stale feedback)."""


class SafetyError(HilError):
    """An interlock tripped (watchdog, stale feedback); the message says which and why."""


class ClusterUnavailableError(HilError):
    """The campaign's Dask cluster cannot be reached or has no worker: nothing could run."""
