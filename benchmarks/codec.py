"""Cost of one frame through the codec: the previous codec, the compiled one, bare cantools.

    python benchmarks/codec.py [--number 20000] [--repeat 7]

Method: every case in this one run, on the same frames. Each figure is the best of ``--repeat``
timings of ``--number`` calls (``timeit``'s rule: the least disturbed timing), in µs per call.
- encode: ``Transmitter.message`` (physical values to a python-can message, range checks, alive
  counter and E2E CRC);
- accept: ``Receiver.accept`` of a stream of genuine frames (counter advancing: CRC, decode,
  range checks, counter check, the ``Decoded`` result), as the first receiver of each frame: the
  database's decode memo is emptied before every call (its clearing is in the figure); "again"
  is the same frame accepted by another receiver (taken from the memo: counter check only);
- cantools decode: bare ``Message.decode(data)`` of the same frame (the reference figure), and bare
  ``Message.encode(values, strict=False)`` beside it;
- previous codec: ``protocol/codec.py`` of the revision before the codec was compiled
  (:data:`PREVIOUS_REV`, ``--previous REV`` for another), checked out from git into a temporary
  folder and imported from there on today's DBC: cantools per frame, range checks on physical
  values, ``cantools.autosar`` profile 2 CRC on ``crccheck``. It needs the git history (a clone).
CRC-8H2F variants over one 8-byte frame: cantools' ``compute_profile2_crc`` (``crccheck``, bit by
bit), the 256-entry table one byte a lookup, the 64 KiB table two bytes a lookup on the frame as
an integer (the one the codec uses), and the C code of ``autosar-e2e`` (``e2e.crc``, if installed).
Targets: encode and accept of one frame, E2E included, <= 10 µs each and <= 3x bare cantools
decode of the same frame.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import timeit
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cantools.autosar.end_to_end import compute_profile2_crc

from protocol import codec, crc

ROOT = Path(__file__).resolve().parents[1]
#: The revision whose ``protocol/codec.py`` is the previous codec: the parent of the commit that
#: compiled it (per-message packers, table-driven CRC).
PREVIOUS_REV = "334cf5c2ef71a71054a7a66fdff196464fc10043"
TARGET_US = 10.0
TARGET_RATIO = 3.0
FRAMES: dict[str, dict[str, Any]] = {
    "ThrustCmd": {"ThrustEnable": 1, "Step": 1234, "ThrustPressure": 12.5, "GroupMask": 1},
    "RigFeedback": {
        "RigState": "Running",
        "Step": 1234,
        "EncoderPosition": 205.125,
        "EndStopRetracted": 0,
        "EndStopExtended": 0,
        "ThrustActive": 1,
    },
    "ControllerDiag": {
        "DiagMux": "Forces",
        "DiagStep": 3,
        "ThrustForce": 1234.5,
        "LoadEstimate": -55.25,
    },
    "Heartbeat_Rig": {
        "NodeState": "Running",
        "AliveCounter": 3,
        "Reason": "None",
        "CrcErrors": 0,
        "CounterErrors": 0,
        "RejectedFrames": 0,
    },
}


AGAIN_US: dict[str, float] = {}  # per message: accept by another receiver of the same frames


def _us(fn: Callable[[], object], number: int, repeat: int) -> float:
    return min(timeit.repeat(fn, number=number, repeat=repeat)) / number * 1e6


def _codec_case(
    mod: Any, name: str, values: dict[str, Any], number: int, repeat: int
) -> tuple[float, float, bytes]:
    db = mod.load()
    tx = mod.Transmitter(db)
    encode_us = _us(lambda: tx.message(name, values), number, repeat)
    sender = mod.Transmitter(db)
    stream = [sender.message(name, values) for _ in range(16)]
    frames = iter(stream * (number * repeat // 16 + 2))
    rx = mod.Receiver(db, names={name})
    memo = getattr(db, "decoded_memo", None)
    if memo is None:  # the previous codec: no memo
        accept_us = _us(lambda: rx.accept(next(frames)), number, repeat)
    else:
        clear, accept = memo.clear, rx.accept
        accept_us = _us(lambda: (clear(), accept(next(frames))), number, repeat)
        again = mod.Receiver(db, names={name})
        again_frames = iter(stream * (number * repeat // 16 + 2))
        primer = mod.Receiver(db, names={name})
        for msg in stream:
            primer.accept(msg)  # in the memo: every frame of the stream
        again_us = _us(lambda: again.accept(next(again_frames)), number, repeat)
        AGAIN_US[name] = again_us
        if again.stats.dropped:
            raise SystemExit(f"{name} frames dropped again: {again.stats.last_error}")
    if rx.stats.dropped:
        raise SystemExit(f"{mod.__name__}: {name} frames dropped: {rx.stats.last_error}")
    return encode_us, accept_us, bytes(stream[0].data)


def previous_codec(rev: str, folder: Path) -> Any:
    """``protocol/codec.py`` of ``rev``, checked out from git into ``folder`` beside today's DBC
    and imported from there (``codec_previous``); its imports (``protocol.errors``) are today's.
    :class:`LookupError` (one line) when git or the revision is not there."""
    try:
        done = subprocess.run(
            ["git", "-C", str(ROOT), "show", f"{rev}:protocol/codec.py"],
            capture_output=True,
            text=True,
            check=False,
        )
    except OSError as err:
        raise LookupError(
            f"the previous codec needs git (a clone of the repository): {err}"
        ) from None
    if done.returncode != 0:
        raise LookupError(f"--previous {rev}: not a revision of this clone ({done.stderr.strip()})")
    path = folder / "codec_previous.py"
    path.write_text(done.stdout)
    shutil.copy(codec.DBC_PATH, folder / "shield_hil.dbc")  # DBC_PATH = its file's neighbour
    spec = importlib.util.spec_from_file_location("codec_previous", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def frames_table(number: int, repeat: int, legacy: Any) -> dict[str, dict[str, float]]:
    out: dict[str, dict[str, float]] = {}
    header = (
        f"  {'message':15s} {'cantools':>9s} {'cantools':>9s} {'previous':>9s} "
        f"{'previous':>9s} {'compiled':>9s} {'compiled':>9s} {'compiled':>9s} {'enc/ct':>7s} "
        f"{'acc/ct':>7s} {'speed-up':>9s}"
    )
    print("one frame, µs per call (best of repeats); ct = bare cantools decode")
    print(header)
    print(
        f"  {'':15s} {'decode':>9s} {'encode':>9s} {'encode':>9s} {'accept':>9s} "
        f"{'encode':>9s} {'accept':>9s} {'again':>9s} {'':>7s} {'':>7s} {'enc/acc':>9s}",
        flush=True,
    )
    for name, values in FRAMES.items():
        old_enc, old_acc, _ = _codec_case(legacy, name, values, number, repeat)
        new_enc, new_acc, data = _codec_case(codec, name, values, number, repeat)
        message = codec.load().message(name)
        full = dict(codec.load().decode(message.frame_id, data).signals)
        ct_dec = _us(lambda: message.decode(data), number, repeat)  # noqa: B023
        ct_enc = _us(lambda: message.encode(full, strict=False), number, repeat)  # noqa: B023
        out[name] = {
            "cantools_decode": ct_dec,
            "cantools_encode": ct_enc,
            "old_encode": old_enc,
            "old_accept": old_acc,
            "encode": new_enc,
            "accept": new_acc,
            "accept_again": AGAIN_US[name],
        }
        print(
            f"  {name:15s} {ct_dec:9.2f} {ct_enc:9.2f} {old_enc:9.2f} {old_acc:9.2f} "
            f"{new_enc:9.2f} {new_acc:9.2f} {AGAIN_US[name]:9.2f} {new_enc / ct_dec:7.2f} "
            f"{new_acc / ct_dec:7.2f} "
            f"{old_enc / new_enc:4.1f}/{old_acc / new_acc:<4.1f}"
        )
    return out


def crc_table(number: int, repeat: int) -> dict[str, float]:
    data = bytes(codec.Transmitter().encode("ThrustCmd", FRAMES["ThrustCmd"])[1])
    word = int.from_bytes(data, "little")
    data_id = codec.load().info["ThrustCmd"].data_id_list[data[1] & 0xF]  # type: ignore[index]
    cases: dict[str, Callable[[], int | None]] = {
        "cantools compute_profile2_crc (crccheck)": lambda: compute_profile2_crc(data, data_id),
        "table, 1 byte a lookup (crc.profile2_crc)": lambda: crc.profile2_crc(data, data_id),
        "table, 2 bytes a lookup (crc.profile2_crc_word)": lambda: crc.profile2_crc_word(
            word, data_id
        ),
    }
    try:
        from e2e.crc import calculate_crc8_h2f  # autosar-e2e, C
    except ImportError:
        print("  (autosar-e2e not installed: its C CRC is not measured)")
    else:
        cases["autosar-e2e C calculate_crc8_h2f(bytes 1..7 + id)"] = lambda: calculate_crc8_h2f(
            data[1:] + bytes((data_id,))
        )
    expected = compute_profile2_crc(data, data_id)
    out = {}
    print("CRC-8H2F, profile 2 CRC of one 8-byte frame, µs per call")
    for label, fn in cases.items():
        assert fn() == expected, label
        out[label] = _us(fn, number, repeat)
        print(
            f"  {label:52s} {out[label]:7.3f}  ({out[label] / out[next(iter(out))]:.3f}x crccheck)"
        )
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--number", type=int, default=20000, help="calls per timing")
    parser.add_argument("--repeat", type=int, default=7, help="timings per figure (best kept)")
    parser.add_argument(
        "--previous", default=PREVIOUS_REV, metavar="REV", help="the previous codec's revision"
    )
    args = parser.parse_args(argv)
    if args.number < 16 or args.repeat < 1:
        print(f"--number {args.number} / --repeat {args.repeat}: need >= 16 and >= 1")
        return 2
    print(f"codec: python {platform.python_version()}, {os.cpu_count()} cores")
    with tempfile.TemporaryDirectory(prefix="codec-previous-") as tmp:
        try:
            previous = previous_codec(args.previous, Path(tmp))
        except LookupError as err:
            print(f"codec: {err}", file=sys.stderr)
            return 2
        print(f"previous codec: protocol/codec.py of {args.previous[:12]}")
        table = frames_table(args.number, args.repeat, previous)
    print()
    crc_table(args.number, args.repeat)
    print()
    ok = True
    for name, f in table.items():
        for key in ("encode", "accept"):
            ratio = f[key] / f["cantools_decode"]
            met = f[key] <= TARGET_US and ratio <= TARGET_RATIO
            ok &= met
            print(
                f"  target {name}.{key} <= {TARGET_US:.0f} µs and <= {TARGET_RATIO:.0f}x "
                f"cantools decode: {f[key]:.2f} µs, {ratio:.2f}x  {'MET' if met else 'NOT MET'}"
            )
    print(f"\nall targets: {'MET' if ok else 'NOT MET'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
