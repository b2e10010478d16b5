"""The codec against the DBC itself: round trips over every signal's range, errors, E2E.

Length: one test per rule of the codec, sharing the DBC and the strategies at the top.
"""

from __future__ import annotations

import random
import re
from pathlib import Path

import can
import pytest
from cantools.autosar.end_to_end import compute_profile2_crc
from cantools.database.errors import DecodeError as CantoolsDecodeError
from cantools.database.namedsignalvalue import NamedSignalValue
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import codec
from protocol.errors import DecodeError, E2EError, EncodeError, UnknownFrameError

DB = codec.load()
REPO = Path(__file__).resolve().parents[2]


def _signal_strategy(signal) -> st.SearchStrategy:
    if signal.choices:
        return st.sampled_from([str(v) for v in signal.choices.values()])
    scale = signal.conversion.scale
    offset = signal.conversion.offset
    lo = round((signal.minimum - offset) / scale)
    hi = round((signal.maximum - offset) / scale)
    return st.integers(min_value=int(lo), max_value=int(hi)).map(lambda raw: raw * scale + offset)


@st.composite
def frames(draw, name: str):
    """Physical values for one frame of ``name``: every plain signal, and one mux group."""
    message = DB.message(name)
    values = {}
    for mux in (s for s in message.signals if s.is_multiplexer):
        values[mux.name] = draw(st.sampled_from(sorted(mux.choices)))
    for signal in message.signals:
        if signal.name in (codec.CRC_SIGNAL, codec.COUNTER_SIGNAL) and DB.info[name].protected:
            continue
        if signal.is_multiplexer:
            continue
        if signal.multiplexer_ids is not None:
            mux_value = values[signal.multiplexer_signal]
            if mux_value not in signal.multiplexer_ids:
                continue
        values[signal.name] = draw(_signal_strategy(signal))
    for mux in (s for s in message.signals if s.is_multiplexer):
        values[mux.name] = str(mux.choices[values[mux.name]])
    return values


@pytest.mark.parametrize("name", DB.names)
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_every_message_round_trips_over_its_range(name: str, data) -> None:
    values = data.draw(frames(name))
    tx = codec.Transmitter(DB)
    msg = tx.message(name, values)
    assert msg.dlc == 8 and not msg.is_extended_id
    decoded = codec.Receiver(DB, names={name}).accept(msg)
    assert decoded is not None, name
    for key, value in values.items():
        got = decoded.signals[key]
        if isinstance(value, str):
            assert got == value
        else:
            scale = DB.message(name).get_signal_by_name(key).conversion.scale
            assert got == pytest.approx(value, abs=scale * 1e-3), key


@pytest.mark.parametrize(
    ("name", "signal", "value"),
    [
        ("ThrustCmd", "ThrustPressure", 40.5),
        ("ThrustCmd", "ThrustPressure", -0.1),
        ("RigFeedback", "EncoderPosition", 50_000.0),
        ("LoadCmd", "LoadForce", -1.0),
        ("OperatorSetpoint", "DesiredSpeed", 40.0),
    ],
)
def test_out_of_range_encode_names_signal_value_and_range(name, signal, value) -> None:
    values = _valid(name)
    values[signal] = value
    with pytest.raises(EncodeError) as err:
        DB.encode(name, values)
    text = str(err.value)
    assert f"{name}.{signal}" in text and repr(float(value)) in text
    assert re.search(r"range \[-?[\d.]+, [\d.]+\]", text)


def _valid(name: str) -> dict:
    return {
        "ThrustCmd": {"ThrustEnable": 1, "Step": 1, "ThrustPressure": 10.0, "GroupMask": 1},
        "RigFeedback": {
            "RigState": "Running",
            "Step": 1,
            "EncoderPosition": 1.0,
            "EndStopRetracted": 0,
            "EndStopExtended": 0,
            "ThrustActive": 1,
        },
        "LoadCmd": {"LoadEnable": 1, "Step": 1, "LoadForce": 300.0},
        "OperatorSetpoint": {"RunRequest": 1, "DesiredSpeed": 1.0, "StartPosition": 205.0},
    }[name]


def test_missing_unknown_and_bad_choice_signals_are_clear_errors() -> None:
    values = _valid("ThrustCmd")
    del values["ThrustPressure"]
    with pytest.raises(EncodeError, match=r"ThrustCmd\.ThrustPressure is required"):
        DB.encode("ThrustCmd", values)
    with pytest.raises(EncodeError, match="has no signal 'Pressure'"):
        DB.encode("ThrustCmd", {**_valid("ThrustCmd"), "Pressure": 1.0})
    with pytest.raises(EncodeError, match="'Sleeping' is not one of"):
        DB.encode("RigFeedback", {**_valid("RigFeedback"), "RigState": "Sleeping"})
    with pytest.raises(EncodeError, match="set by the codec"):
        DB.encode("ThrustCmd", {**_valid("ThrustCmd"), "E2E_Counter": 3})
    with pytest.raises(UnknownFrameError, match="unknown message 'Thrust'"):
        DB.encode("Thrust", {})


def test_decode_errors_are_the_projects_own() -> None:
    with pytest.raises(UnknownFrameError, match="0x7FF"):
        DB.decode(0x7FF, bytes(8))
    frame_id, data = codec.Transmitter(DB).encode("ThrustCmd", _valid("ThrustCmd"))
    with pytest.raises(DecodeError, match="must have 8 data bytes, got 4"):
        DB.decode(frame_id, data[:4])
    # a raw pressure above 40 MPa decodes in cantools silently; the codec refuses it
    raw = bytearray(data)
    raw[4:6] = (45_000).to_bytes(2, "little")
    raw[0] = DB._crc(raw, DB.info["ThrustCmd"].data_id_list)
    with pytest.raises(DecodeError, match=r"ThrustPressure = 45\.0 MPa is outside its range"):
        DB.decode(frame_id, raw)


@pytest.mark.parametrize("name", [n for n in DB.names if DB.info[n].protected])
def test_e2e_catches_every_single_bit_corruption(name: str) -> None:
    tx = codec.Transmitter(DB)
    for _ in range(16):  # every counter value, so every Data ID of the list
        frame_id, data = tx.encode(name, _any_valid(name))
        DB.decode(frame_id, data)  # the clean frame passes
        for bit in range(64):
            bad = bytearray(data)
            bad[bit // 8] ^= 1 << (bit % 8)
            with pytest.raises(E2EError):
                DB.decode(frame_id, bytes(bad))


def _any_valid(name: str) -> dict:
    extra = {
        "BenchSync": {"RunMode": "Lockstep", "SyncCommand": "Run", "Step": 12, "Period": 80.0},
        "RigPressures": {"Step": 3, "ThrustPressure": 12.3, "LoadPressure": 4.5},
        "Status_Rig": {"RigState": "Running", "Step": 7, "EncoderPosition": 1.0, "Answered": 1},
        "Status_Controller": {"NodeState": "Running", "Step": 7, "Answered": 1},
    }
    return extra[name] if name in extra else _valid(name)


def test_masquerade_as_another_message_fails_the_crc() -> None:
    """The Data ID differs per message: a ThrustCmd payload sent under LoadCmd's id is caught."""
    _, data = codec.Transmitter(DB).encode("ThrustCmd", _valid("ThrustCmd"))
    with pytest.raises(E2EError):
        DB.decode(DB.frame_id("LoadCmd"), data)


def _msg(frame_id: int, data: bytes, *, extended: bool = False) -> can.Message:
    return can.Message(arbitration_id=frame_id, data=data, is_extended_id=extended)


def test_receiver_drops_repeated_and_skipped_counters_and_counts_them() -> None:
    tx = codec.Transmitter(DB)
    rx = codec.Receiver(DB, names={"ThrustCmd"}, max_counter_jump=1)
    first = tx.message("ThrustCmd", _valid("ThrustCmd"))
    assert rx.accept(first) is not None
    assert rx.accept(first) is None  # replayed: same counter
    assert rx.stats.counter_repeats == 1
    tx.message("ThrustCmd", _valid("ThrustCmd"))  # lost on the way
    third = tx.message("ThrustCmd", _valid("ThrustCmd"))
    assert rx.accept(third) is None  # counter jumped by 2
    assert rx.stats.counter_sequence_errors == 1
    # the dropped frame did not move the state: the next frames stay out of the window until the
    # sender's counter comes round to last + 1 (14 frames later), then the stream is accepted again
    late = [rx.accept(tx.message("ThrustCmd", _valid("ThrustCmd"))) is not None for _ in range(15)]
    assert late == [False] * 14 + [True]
    assert rx.stats.counter_errors == 16 and rx.stats.accepted == 2
    rx.reset_counters()
    assert rx.accept(third) is not None  # after a reset any counter is the first


def test_counter_wraps_from_15_to_0_without_error() -> None:
    tx = codec.Transmitter(DB)
    rx = codec.Receiver(DB, names={"RigFeedback"})
    for _ in range(40):
        assert rx.accept(tx.message("RigFeedback", _valid("RigFeedback"))) is not None
    assert rx.stats.dropped == 0


def test_garbage_never_stops_a_receiver() -> None:
    tx = codec.Transmitter(DB)
    rx = codec.Receiver(DB)
    good = tx.message("ThrustCmd", _valid("ThrustCmd"))
    garbage = [
        _msg(0x7FF, bytes(8)),  # unknown id
        _msg(0x1ABCDEF, bytes(8), extended=True),  # extended id
        _msg(good.arbitration_id, bytes(good.data[:3])),  # short frame
        _msg(good.arbitration_id, bytes([good.data[0] ^ 0xFF]) + bytes(good.data[1:])),  # bad CRC
        _msg(DB.frame_id("ControllerDiag"), bytes([9]) + bytes(7)),  # unknown multiplexer value
        _msg(DB.frame_id("Heartbeat_Rig"), bytes([0x0F]) + bytes(7)),  # NodeState 15: no such state
    ]
    for msg in garbage:
        assert rx.accept(msg) is None
    assert rx.accept(good) is not None
    s = rx.stats
    assert (s.unknown_id, s.malformed, s.crc_errors, s.out_of_range) == (2, 2, 1, 1)


def test_no_can_id_or_byte_layout_outside_the_protocol() -> None:
    """One protocol source: ids and struct packing only in protocol/ (style rule 2)."""
    ids = {f"0x{DB.frame_id(n):03x}" for n in DB.names} | {
        f"0x{DB.frame_id(n):x}" for n in DB.names
    }
    offenders = []
    for pkg in ("bench", "rig_emulator", "controller"):
        for path in (REPO / pkg).rglob("*.py"):
            text = path.read_text().lower()
            if "import struct" in text or "struct.pack" in text:
                offenders.append(f"{path}: struct")
            offenders += [f"{path}: {i}" for i in ids if re.search(rf"\b{i}\b", text)]
    assert offenders == []


def test_default_receiver_accepts_a_fresh_frame_after_lost_ones_like_e2e_profile_2() -> None:
    tx = codec.Transmitter(DB)
    rx = codec.Receiver(DB, names={"ThrustCmd"})  # MaxDeltaCounter 3
    assert rx.accept(tx.message("ThrustCmd", _valid("ThrustCmd"))) is not None
    for lost in (1, 2):
        for _ in range(lost):
            tx.message("ThrustCmd", _valid("ThrustCmd"))  # lost on the way
        assert rx.accept(tx.message("ThrustCmd", _valid("ThrustCmd"))) is not None  # OK, some lost
    assert (rx.stats.counter_jumps, rx.stats.frames_lost, rx.stats.dropped) == (2, 3, 0)
    for _ in range(3):
        tx.message("ThrustCmd", _valid("ThrustCmd"))
    assert rx.accept(tx.message("ThrustCmd", _valid("ThrustCmd"))) is None  # wrong sequence
    assert rx.stats.counter_sequence_errors == 1 and rx.stats.counter_errors == 1


def _thrust(counter: int, step: int, pressure: float = 10.0) -> can.Message:
    values = {"ThrustEnable": 1, "Step": step, "ThrustPressure": pressure, "GroupMask": 1}
    return _msg(DB.frame_id("ThrustCmd"), DB.encode("ThrustCmd", values, counter=counter))


def test_a_stale_frame_does_not_make_the_next_genuine_one_drop() -> None:
    rx = codec.Receiver(DB, names={"ThrustCmd"})
    frames = [_thrust(5, 100), _thrust(6, 101), _thrust(0, 90), _thrust(7, 102)]
    assert [rx.accept(m) is not None for m in frames] == [True, True, False, True]
    assert rx.stats.counter_sequence_errors == 1 and rx.stats.accepted == 3


MAX_DELTA = codec.DEFAULT_MAX_COUNTER_JUMP
#: a replay of a frame sent up to REACH counts before the last accepted one lands outside the
#: window of the 4-bit counter (an older one is the nodes' Step check's to reject)
REACH = codec.COUNTER_MODULO - MAX_DELTA - 1


@settings(max_examples=150, deadline=None)
@given(data=st.data(), first=st.integers(0, 15), n=st.integers(1, 40))
def test_no_interleaving_of_replays_stale_and_random_frames_drops_a_genuine_frame(
    data, first: int, n: int
) -> None:
    """A genuine stream (losses of up to MaxDeltaCounter - 1 frames in a row) interleaved with
    replays of its own recent frames, valid frames with a counter outside the window, and random
    bytes: every genuine frame is accepted, every injected one dropped."""
    rx = codec.Receiver(DB, names={"ThrustCmd"})
    counter, step = first, 1000
    delivered: list[tuple[int, can.Message]] = []
    for i in range(n):
        if i:
            gap = data.draw(st.integers(1, MAX_DELTA), label="gap")  # gap - 1 frames lost
            counter, step = (counter + gap) % 16, step + gap
        pressure = data.draw(st.integers(0, 40_000), label="pressure") / 1000
        genuine = _thrust(counter, step, pressure)
        assert rx.accept(genuine) is not None, (i, rx.stats.last_error)
        delivered.append((step, genuine))
        for _ in range(data.draw(st.integers(0, 4), label="injected")):
            kind = data.draw(st.sampled_from(["replay", "out-of-window", "random"]), label="kind")
            if kind == "replay":
                recent = [m for k, m in delivered if step - k <= REACH]
                bad = data.draw(st.sampled_from(recent), label="replayed")
            elif kind == "out-of-window":
                delta = data.draw(st.sampled_from([0, *range(MAX_DELTA + 1, 16)]), label="delta")
                old = step - data.draw(st.integers(0, 500), label="age")
                bad = _thrust((counter + delta) % 16, old % 65536)
            else:
                raw = bytearray(data.draw(st.binary(min_size=8, max_size=8), label="bytes"))
                crc = DB._crc(raw, DB.info["ThrustCmd"].data_id_list)
                if raw[0] == crc:
                    raw[0] ^= 0x01  # a random frame, not a forgery that happens to pass the CRC
                bad = _msg(DB.frame_id("ThrustCmd"), bytes(raw))
            accepted = rx.accept(bad)
            assert accepted is None, (kind, bytes(bad.data).hex())
    assert rx.stats.accepted == n


@settings(max_examples=60, deadline=None)
@given(first=st.integers(0, 15), n=st.integers(2, 40), copies=st.integers(1, 3))
def test_every_duplicate_is_dropped_and_counted(first: int, n: int, copies: int) -> None:
    rx = codec.Receiver(DB, names={"ThrustCmd"})
    for i in range(n):
        msg = _thrust((first + i) % 16, i)
        assert rx.accept(msg) is not None
        for _ in range(copies):
            assert rx.accept(msg) is None
    assert rx.stats.counter_repeats == n * copies and rx.stats.accepted == n


# -- the compiled codec against cantools, the reference ------------------------------------------


def _cantools_frame(name: str, values: dict, counter: int) -> bytes:
    """The frame as cantools alone encodes it (strict), E2E CRC by cantools' own profile 2 code."""
    message = DB.message(name)
    full = dict(values)
    ids = DB.info[name].data_id_list
    if ids is not None:
        full.update({codec.CRC_SIGNAL: 0, codec.COUNTER_SIGNAL: counter})
    data = bytearray(message.encode(full, strict=True))
    if ids is not None:
        data[0] = compute_profile2_crc(bytes(data), ids[counter])
    return bytes(data)


def _named(decoded: dict) -> dict:
    return {k: (str(v) if isinstance(v, NamedSignalValue) else v) for k, v in decoded.items()}


@pytest.mark.parametrize("name", DB.names)
@settings(max_examples=150, deadline=None)
@given(data=st.data(), counter=st.integers(0, 15))
def test_compiled_codec_equals_cantools_on_every_message(name: str, data, counter: int) -> None:
    values = data.draw(frames(name))
    frame = DB.encode(name, values, counter=counter)
    assert frame == _cantools_frame(name, values, counter)
    decoded = DB.decode(DB.frame_id(name), frame).signals
    reference = _named(DB.message(name).decode(frame, decode_choices=True, scaling=True))
    assert decoded == reference
    assert all(type(decoded[k]) is type(reference[k]) for k in reference)


def _in_dbc_range(name: str, decoded: dict) -> bool:
    for key, value in decoded.items():
        signal = DB.message(name).get_signal_by_name(key)
        if signal.choices:
            if not isinstance(value, NamedSignalValue):
                return False
        elif not signal.minimum - 1e-9 <= value <= signal.maximum + 1e-9:
            return False
    return True


@pytest.mark.parametrize("name", DB.names)
@settings(max_examples=150, deadline=None)
@given(payload=st.binary(min_size=8, max_size=8))
def test_compiled_decode_of_any_payload_equals_cantools_or_refuses_what_is_out_of_range(
    name: str, payload: bytes
) -> None:
    layout = DB.layouts[name]
    got = layout.unpack(int.from_bytes(payload, "little"))
    try:
        reference = DB.message(name).decode(payload, decode_choices=True, scaling=True)
    except CantoolsDecodeError:  # cantools refuses an unknown multiplexer value
        assert got is None
        return
    if _in_dbc_range(name, reference):
        assert got == _named(reference)
    else:
        assert got is None
        assert re.search("outside its range|is not one of", str(layout.explain(payload, 0)))


def test_table_crc_equals_autosar_e2e_c_code_and_cantools() -> None:
    e2e_crc = pytest.importorskip("e2e.crc")
    e2e_p02 = pytest.importorskip("e2e.p02")
    from protocol import crc

    assert crc.crc8h2f(b"123456789") == e2e_crc.calculate_crc8_h2f(b"123456789") == 0xDF
    rng = random.Random(7)
    for name in (n for n in DB.names if DB.info[n].protected):
        ids = DB.info[name].data_id_list
        for _ in range(200):
            data = bytearray(rng.randbytes(8))
            data[0] = crc.profile2_crc(data, ids[data[1] & 0xF])
            word = int.from_bytes(data, "little")
            assert data[0] == crc.profile2_crc_word(word, ids[data[1] & 0xF])
            assert data[0] == compute_profile2_crc(bytes(data), ids[data[1] & 0xF])
            assert e2e_p02.e2e_p02_check(bytes(data), bytes(ids), length=8)


def test_a_receiver_decodes_only_the_messages_it_subscribes_to() -> None:
    rx = codec.Receiver(DB, names={"ThrustCmd"})
    garbage = _msg(DB.frame_id("RigFeedback"), bytes([0xFF] * 8))  # bad CRC, bad RigState
    assert rx.accept(garbage) is None
    assert (rx.stats.ignored, rx.stats.dropped) == (1, 0)  # not looked at, so not a drop
    assert set(rx._subscribed) == {DB.frame_id("ThrustCmd")}
    everything = codec.Receiver(DB)
    assert everything.accept(garbage) is None and everything.stats.crc_errors == 1


def test_a_frame_its_node_finds_implausible_never_moves_the_counter() -> None:
    """A garbage frame that passed the CRC by chance (here: a command for a step not yet run)
    is dropped before the counter check, so the genuine stream goes on undisturbed."""
    tx = codec.Transmitter(DB)
    rx = codec.Receiver(DB, names=["ThrustCmd"])
    rx.plausible["ThrustCmd"] = lambda signals: int(signals["Step"]) <= 100
    cmd = {"ThrustEnable": 1, "ThrustPressure": 10.0, "GroupMask": 1}
    accepted = [
        rx.accept(tx.message("ThrustCmd", {**cmd, "Step": step})) is not None
        for step in (98, 99, 40000, 40001, 100)
    ]
    assert accepted == [True, True, False, False, True]
    assert rx.stats.implausible == 2 and rx.stats.counter_errors == 0
    assert "implausible" in rx.stats.last_error


# -- the fast path: messages built without __init__, one decode shared by the receivers --------


@given(
    frame_id=st.integers(0, 0x7FF),
    data=st.binary(min_size=0, max_size=8),
    timestamp=st.floats(0.0, 1e6, allow_nan=False),
)
def test_new_message_is_the_message_can_message_builds(
    frame_id: int, data: bytes, timestamp: float
) -> None:
    from protocol.e2e import new_message

    fast = new_message(frame_id, data, timestamp)
    ref = can.Message(arbitration_id=frame_id, data=data, is_extended_id=False, timestamp=timestamp)
    assert type(fast) is can.Message
    for slot in can.Message.__slots__:
        if slot != "__weakref__":
            assert getattr(fast, slot) == getattr(ref, slot), slot
    assert fast.equals(ref)
    assert str(fast) == str(ref)


def test_make_decoded_is_the_frozen_dataclass() -> None:
    from protocol.dbc import Decoded, make_decoded

    fast = make_decoded("ThrustCmd", {"ThrustPressure": 1.5}, 0.25, 0x101)
    assert fast == Decoded("ThrustCmd", {"ThrustPressure": 1.5}, 0.25, 0x101)
    with pytest.raises(AttributeError):
        fast.name = "LoadCmd"  # type: ignore[misc]


def test_receivers_of_one_frame_share_its_decode_but_keep_their_own_checks() -> None:
    from protocol.dbc import MEMO_FRAMES

    db = codec.load()
    tx = codec.Transmitter(db)
    a = codec.Receiver(db, names={"ThrustCmd"})
    b = codec.Receiver(db, names={"ThrustCmd"})
    msg = tx.message("ThrustCmd", _valid("ThrustCmd"))
    da = a.accept(msg)
    db_ = b.accept(msg)
    assert da is not None and db_ is not None
    assert db_ is da  # decoded once
    assert da.signals == DB.decode(msg.arbitration_id, bytes(msg.data)).signals
    # the same frame again: a repeat for both, each counts its own (the memo does not hide it)
    assert a.accept(msg) is None and b.accept(msg) is None
    assert (a.stats.counter_repeats, b.stats.counter_repeats) == (1, 1)
    # a corrupted copy: a CRC error in every receiver, never kept in the memo
    bad = bytearray(tx.message("ThrustCmd", _valid("ThrustCmd")).data)
    bad[3] ^= 0x10
    corrupt = can.Message(arbitration_id=msg.arbitration_id, data=bad, is_extended_id=False)
    before = len(db.decoded_memo)
    assert a.accept(corrupt) is None and b.accept(corrupt) is None
    assert (a.stats.crc_errors, b.stats.crc_errors) == (1, 1)
    assert len(db.decoded_memo) == before
    # a receiver that never saw a frame still decodes it in full
    c = codec.Receiver(db, names={"ThrustCmd"})
    fresh = tx.message("ThrustCmd", _valid("ThrustCmd"))
    assert c.accept(fresh) is not None and c.stats.accepted == 1
    # bounded whatever the traffic
    for _ in range(4 * MEMO_FRAMES):
        assert a.accept(tx.message("ThrustCmd", _valid("ThrustCmd"))) is not None
    assert len(db.decoded_memo) <= MEMO_FRAMES
