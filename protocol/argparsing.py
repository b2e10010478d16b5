"""Command-line parsing shared by every entry point: one line per bad value, exit 2.

``argparse`` prints its usage block and exits 2 on a bad option; :class:`OneLineParser` says the
same in one line (``prog: error: --latency-s: 'nan' is not a finite number; valid: [0, 10]``)
and raises :class:`ConfigError`, so a caller running ``main(argv)`` in a thread gets an exit
code, never a ``SystemExit``. The value types name their valid range.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable, Sequence
from typing import NoReturn

from protocol.errors import ConfigError


class OneLineParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one-line :class:`ConfigError` (``--help`` still
    exits 0 through ``SystemExit``)."""

    def error(self, message: str) -> NoReturn:
        raise ConfigError(f"{message} (see {self.prog} --help)")

    def parse(self, argv: Sequence[str] | None) -> argparse.Namespace:
        """``parse_args`` that also refuses text that is not valid in a command line."""
        args = list(argv) if argv is not None else sys.argv[1:]
        for arg in args:
            if "\0" in arg or any(0xD800 <= ord(c) <= 0xDFFF for c in arg):
                raise ConfigError(f"argument {arg[:40]!r} is not valid text (non-UTF-8 bytes?)")
        return self.parse_args(args)


def finite_float(lo: float, hi: float, *, unit: str = "") -> Callable[[str], float]:
    """An argparse type: a finite number in ``[lo, hi]``."""

    def parse(text: str) -> float:
        rng = f"[{lo:g}, {hi:g}]{' ' + unit if unit else ''}"
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{text[:40]!r} is not a number; valid: {rng}"
            ) from None
        if not math.isfinite(value) or not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"{text[:40]!r} is out of range; valid: {rng}")
        return value

    return parse


def bounded_int(lo: int, hi: int) -> Callable[[str], int]:
    """An argparse type: an integer in ``[lo, hi]``."""

    def parse(text: str) -> int:
        try:
            value = int(text) if len(text) <= 40 else None
        except ValueError:
            value = None
        if value is None or not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"{text[:40]!r} is not an integer in [{lo}, {hi}]")
        return value

    return parse


#: Seeds: what numpy's and python's generators accept without surprise (64 bits).
SEED = bounded_int(0, 2**64 - 1)
