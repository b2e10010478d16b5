"""Lockstep: the rig holds ``BenchSync(k)`` Run while the ``ThrustCmd(k-1)`` the bench has is still
in flight (docs/hil.md "Lockstep").

Frames of different senders are not ordered with respect to each other (zenoh, a CAN gateway), but
frames of one sender are: the controller's ``ThrustCmd(j)``, its diagnostics of step j (sent right
after it) or its ``Status_Controller`` "answered j" each prove that step j is answered (the command
arrived, or is lost). No wall-clock threshold: the held sync is released by evidence only.
"""

from __future__ import annotations

from typing import Any

from protocol import codec


def answered_step(name: str, sig: dict[str, Any], k_last: int) -> int:
    """The step a controller frame proves answered (-1: none)."""
    if name == "ControllerDiag":
        return codec.nearest_step(int(sig["DiagStep"]), k_last, 16)
    if name == "ThrustCmd" or int(sig["Answered"]) == 1:
        return codec.nearest_step(int(sig["Step"]), k_last)
    return -1


class SyncHold:
    """The last step the controller answered, and the sync held until it answers the one before."""

    def __init__(self) -> None:
        self.answered = -1
        self.held: tuple[dict[str, Any], float] | None = None  # (BenchSync signals, arrival)

    def note(self, j: int, k_last: int) -> None:
        """Step ``j`` is answered (never beyond the last step run)."""
        self.answered = max(self.answered, min(j, k_last))

    def should_hold(self, sig: dict[str, Any], running: bool, k_last: int | None) -> bool:
        """Hold ``BenchSync(k)`` Run in lockstep while step k-1 is not answered."""
        if sig["SyncCommand"] != "Run" or sig["RunMode"] != "Lockstep" or not running:
            return False
        if k_last is None:
            return False
        k = int(sig["Step"])
        return k > k_last and self.answered < k - 1

    def releasable(self) -> bool:
        """A sync is held and the step before it is now answered."""
        return self.held is not None and self.answered >= int(self.held[0]["Step"]) - 1

    def take(self) -> dict[str, Any] | None:
        """The held sync's signals (and no longer held), or None."""
        if self.held is None:
            return None
        sig, _ = self.held
        self.held = None
        return sig
