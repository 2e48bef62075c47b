"""The heli dialect: generation, round trips of every message, JSON form, strict decoding."""

import json
import os
import random
import socket
import string
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from helisitl.protocol import dialect, frames, jsonform
from helisitl.protocol.constants import AXIS_ALL, GCS_COMPID, GCS_SYSID
from helisitl.protocol.frames import FrameDecoder, FrameEncoder, LinkCounters

mod = dialect.load()
HELI_MESSAGES = [c for c in dialect.message_classes().values() if c.id in dialect.ID_RANGE]
ALL_MESSAGES = sorted(dialect.message_classes().values(), key=lambda c: c.id)

_INT_RANGES = {
    "int8_t": (-128, 127),
    "uint8_t": (0, 255),
    "int16_t": (-32768, 32767),
    "uint16_t": (0, 65535),
    "int32_t": (-(2**31), 2**31 - 1),
    "uint32_t": (0, 2**32 - 1),
    "int64_t": (-(2**63), 2**63 - 1),
    "uint64_t": (0, 2**64 - 1),
    "uint8_t_mavlink_version": (0, 255),
}


def random_value(rng: random.Random, ftype: str, array_len: int):
    def one():
        if ftype == "float":
            return float(np.float32(rng.uniform(-1e4, 1e4)))  # exactly representable on the wire
        if ftype == "double":
            return rng.uniform(-1e9, 1e9) * rng.choice((1.0, 1e-9, 1e-300))
        lo, hi = _INT_RANGES[ftype]
        return rng.randint(lo, hi)

    if ftype == "char":
        return "".join(rng.choice(string.ascii_letters) for _ in range(rng.randint(1, array_len)))
    if array_len:
        return [one() for _ in range(array_len)]
    return one()


def random_message(cls, rng: random.Random):
    values = []
    for i, name in enumerate(cls.fieldnames):
        j = cls.ordered_fieldnames.index(name)
        values.append(random_value(rng, cls.fieldtypes[i], cls.array_lengths[j]))
    msg = cls(*[v.encode() if isinstance(v, str) else v for v in values])
    return msg, dict(zip(cls.fieldnames, values, strict=True))


def test_importing_the_dialect_selects_mavlink2():
    assert os.environ["MAVLINK20"] == "1"
    assert mod.WIRE_PROTOCOL_VERSION == "2.0"
    import pymavlink.dialects.v20 as v20

    assert sys.modules[dialect.MODULE_NAME] is mod
    assert v20.heli is mod


def test_private_messages_use_the_reserved_block_and_fit_a_frame():
    names = {c.msgname: c.id for c in HELI_MESSAGES}
    assert names == {
        "HELI_BOUNDARY": 52100,
        "HELI_BOUNDARY_ACK": 52101,
        "HELI_BOUNDARY_REQUEST": 52102,
        "HELI_TRAJECTORY": 52103,
        "HELI_TRAJECTORY_ACK": 52104,
        "HELI_CTRL_POS": 52110,
        "HELI_CTRL_ATT": 52111,
        "HELI_SIM_TRUTH": 52112,
        "HELI_CTRL_USER": 52113,
        "HELI_LINK_STATS": 52120,
    }
    for cls in HELI_MESSAGES:
        assert cls.unpacker.size <= 255, cls.msgname


def test_enums_have_the_documented_values():
    assert [
        mod.HELI_AXIS_X,
        mod.HELI_AXIS_Y,
        mod.HELI_AXIS_Z,
        mod.HELI_AXIS_PHI,
        mod.HELI_AXIS_THETA,
        mod.HELI_AXIS_PSI,
    ] == [0, 1, 2, 3, 4, 5]
    assert [
        mod.HELI_RESULT_ACCEPTED,
        mod.HELI_RESULT_NOT_FINITE,
        mod.HELI_RESULT_INVERTED,
        mod.HELI_RESULT_NO_MARGIN,
        mod.HELI_RESULT_IN_PAST,
        mod.HELI_RESULT_BAD_AXIS,
        mod.HELI_RESULT_TOO_MANY_TERMS,
        mod.HELI_RESULT_DENIED,
    ] == list(range(8))


def test_signal_terms_are_doubles_so_signals_travel_exactly():
    cls = mod.MAVLink_heli_boundary_message
    types = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
    for side in ("lower", "upper"):
        assert types[f"{side}_c"] == "double"
        for part in "awp":
            assert types[f"{side}_{part}"] == "double"
    third = 1.0 / 3.0
    msg = mod.MAVLink_heli_trajectory_message(
        1, 1, 7, mod.HELI_AXIS_Z, 10**12, 14.0 + third, 2, [third, 1e-7, 0], [0.1, 0.02, 0], [np.pi / 2, -third, 0]
    )
    back = FrameDecoder().decode(FrameEncoder(GCS_SYSID, GCS_COMPID).pack(msg))
    assert back.c == 14.0 + third and back.a == [third, 1e-7, 0.0] and back.p[0] == np.pi / 2


@pytest.mark.parametrize("cls", HELI_MESSAGES, ids=lambda c: c.msgname)
def test_every_heli_message_round_trips_with_all_fields(cls):
    rng = random.Random(cls.id)
    for _ in range(20):
        msg, values = random_message(cls, rng)
        frame = FrameEncoder(42, 7).pack(msg)
        parsed = dialect.new_mav(1, 1).parse_buffer(frame)  # pymavlink's own parser
        assert len(parsed) == 1
        back = parsed[0]
        assert back.get_type() == cls.msgname
        assert (back.get_srcSystem(), back.get_srcComponent()) == (42, 7)
        assert {name: getattr(back, name) for name in cls.fieldnames} == values


def test_every_message_of_the_dialect_round_trips_through_the_strict_decoder():
    rng = random.Random(1)
    decoder = FrameDecoder()
    encoder = FrameEncoder(1, 1)
    for cls in ALL_MESSAGES:
        msg, values = random_message(cls, rng)
        back = decoder.decode(encoder.pack(msg))
        assert back is not None, cls.msgname
        got = {name: getattr(back, name) for name in cls.fieldnames}
        if cls.msgname == "HEARTBEAT":
            values["mavlink_version"] = got["mavlink_version"]  # pymavlink may stamp its own
        assert got == values, cls.msgname
    assert decoder.counters.frames_ok == len(ALL_MESSAGES)
    assert decoder.counters.dropped == 0


def test_json_form_gives_the_values_pymavlink_decodes_for_every_message():
    rng = random.Random(2)
    encoder = FrameEncoder(1, 1)
    for cls in ALL_MESSAGES:
        msg, _ = random_message(cls, rng)
        frame = encoder.pack(msg)
        ref = FrameDecoder().decode(frame)
        layout = jsonform.layouts()[cls.id]
        items = layout.unpack(frame[10 : 10 + frame[1]])
        as_dict = layout.to_dict(items)
        as_json = json.loads(layout.to_json(items))
        for i, name in enumerate(cls.fieldnames):
            expected = getattr(ref, name)
            assert as_dict[name] == expected, (cls.msgname, name)
            if cls.fieldtypes[i] == "float":  # 9 digits: the same float32 comes back
                assert np.array_equal(np.float32(as_json[name]), np.float32(expected)), (cls.msgname, name)
            else:
                assert as_json[name] == expected, (cls.msgname, name)


def test_json_form_moves_nan_and_infinity_to_nonfinite():
    nan, inf = float("nan"), float("inf")
    odo = mod.MAVLink_odometry_message(
        5, 1, 8, 1.0, inf, -inf, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, [nan] + [0.0] * 20, [nan] * 21, 0, 0, 0
    )
    bound = mod.MAVLink_heli_boundary_message(
        1, 1, 0, 0, 0, nan, 0, [0] * 3, [0] * 3, [0] * 3, 2.5, 1, [inf, 0, 0], [0.1, 0, 0], [0] * 3
    )
    for msg in (odo, bound):
        frame = FrameEncoder(1, 1).pack(msg)
        layout = jsonform.layouts()[msg.id]
        text = layout.to_json(layout.unpack(frame[10 : 10 + frame[1]]))
        data = json.loads(text)  # strict JSON: NaN only inside the _nonfinite strings
        assert "NaN" not in text.split('"_nonfinite"')[0] and None not in data.values()
        moved = dict(e.split("=", 1) for e in data["_nonfinite"])
        if msg is odo:
            assert "y" not in data and moved["y"] == "Infinity" and moved["z"] == "-Infinity" and data["x"] == 1
            assert json.loads(moved["pose_covariance"])[1:] == [0] * 20 and "velocity_covariance" not in data
        else:
            assert moved["lower_c"] == "NaN" and moved["upper_a"] == "[Infinity,0.0,0.0]" and data["upper_c"] == 2.5


def test_json_schema_describes_every_field_with_arrays_as_arrays():
    layout = jsonform.layout_by_name("HELI_CTRL_POS")
    schema = layout.json_schema()
    assert schema["title"] == "HELI_CTRL_POS" and schema["type"] == "object"
    assert set(schema["properties"]) == set(mod.MAVLink_heli_ctrl_pos_message.fieldnames) | {"_nonfinite"}
    assert schema["properties"]["pos_d"]["type"] == "array"
    assert schema["properties"]["pos_d"]["minItems"] == 3 == schema["properties"]["pos_d"]["maxItems"]
    assert schema["properties"]["thrust"]["type"] == "number"  # one type per field (Lichtblick's reader)
    assert schema["properties"]["time_usec"]["type"] == "integer"
    text_schema = jsonform.layout_by_name("STATUSTEXT").json_schema()
    assert text_schema["properties"]["text"] == {"type": "string"}


def test_generation_is_skipped_when_up_to_date_and_redone_when_the_sources_change(tmp_path):
    target = dialect._generate(tmp_path)
    stamp = tmp_path / "heli.sha256"
    assert target.exists() and stamp.read_text().strip() == dialect._source_hash()
    assert list((tmp_path / "__pycache__").glob("heli.*.pyc")), "the module is byte-compiled"
    first = target.stat().st_mtime_ns
    dialect._generate(tmp_path)
    assert target.stat().st_mtime_ns == first, "up to date: not regenerated"
    stamp.write_text("stale\n")  # as if heli.xml had changed since
    target.write_text("# outdated\n")
    dialect._generate(tmp_path)
    assert "MAVLink_heli_boundary_message" in target.read_text()
    assert stamp.read_text().strip() == dialect._source_hash()


def test_generated_module_goes_to_a_user_cache_when_the_package_is_read_only(tmp_path, monkeypatch):
    here = dialect._HERE / "generated"
    real = dialect._writable_dir
    monkeypatch.setattr(dialect, "_writable_dir", lambda p: False if p == here else real(p))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert dialect._output_dir() == tmp_path / "heli-sitl" / "dialect"


def test_mavutil_connections_speak_the_dialect():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    rx = dialect.mavlink_connection(f"udpin:127.0.0.1:{port}")
    tx = dialect.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=9)
    try:
        tx.mav.heli_boundary_request_send(1, 1, AXIS_ALL)
        msg = rx.recv_match(type="HELI_BOUNDARY_REQUEST", blocking=True, timeout=5)
        assert msg is not None and msg.axis == AXIS_ALL and msg.get_srcSystem() == 9
    finally:
        rx.close()
        tx.close()


# -- the strict receive path ------------------------------------------------------------


def good_frame(k: int = 0) -> bytes:
    return FrameEncoder(1, 1).pack(mod.MAVLink_heli_ctrl_pos_message(k, *([[0.5, -1.0, float(k)]] * 14), 3.0))


def test_every_single_bit_flip_is_rejected_and_counted_once():
    frame = good_frame(3)
    decoder = FrameDecoder()
    for bit in range(len(frame) * 8):
        bad = bytearray(frame)
        bad[bit // 8] ^= 1 << (bit % 8)
        before = decoder.counters.dropped
        assert decoder.decode(bytes(bad)) is None, bit
        assert decoder.counters.dropped == before + 1
        assert decoder.decode(frame) is not None  # the next good frame is unaffected
    c = decoder.counters
    assert c.frames_ok == len(frame) * 8
    assert c.bad_crc > 0 and c.bad_length > 0 and c.unknown_id > 0


def test_each_kind_of_bad_frame_is_counted_under_its_reason():
    frame = good_frame()
    unknown = bytearray(frame)
    unknown[7:10] = (52199).to_bytes(3, "little")  # a free id: no CRC seed, must not pass
    cases = {
        "bad_length": [frame[:-1], frame[:5], b"", b"\x00" * 30, frame + b"\x00", bytes([0xFD, 3]) + frame[2:]],
        "bad_crc": [frame[:-2] + bytes([frame[-2] ^ 0xFF, frame[-1]])],
        "unknown_id": [bytes(unknown)],
    }
    for reason, bads in cases.items():
        decoder = FrameDecoder()
        for bad in bads:
            assert decoder.decode(bad) is None
            assert decoder.validate(bad) is None
        assert getattr(decoder.counters, reason) == 2 * len(bads), reason
        assert decoder.counters.dropped == 2 * len(bads)


def test_unknown_incompatibility_flags_are_rejected():
    bad = bytearray(good_frame())
    bad[2] |= 0x02
    decoder = FrameDecoder()
    assert decoder.decode(bytes(bad)) is None and decoder.counters.bad_length == 1


def test_a_datagram_of_several_frames_keeps_the_good_ones():
    a, b, c = good_frame(1), good_frame(2), good_frame(3)
    corrupt = bytearray(b)
    corrupt[20] ^= 0x10
    decoder = FrameDecoder()
    got = decoder.decode_datagram(a + bytes(corrupt) + c)
    assert [m.time_usec for m in got] == [1, 3]
    assert decoder.counters.bad_crc == 1
    # a truncated tail is dropped, what came before it is kept
    got = decoder.decode_datagram(a + c[:-4])
    assert [m.time_usec for m in got] == [1] and decoder.counters.bad_length == 1


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_random_bytes_never_crash_the_decoder(data):
    decoder = FrameDecoder()
    decoder.decode(data)
    decoder.validate(data)
    decoder.decode_datagram(data)
    assert decoder.decode(good_frame(5)).time_usec == 5


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 190), st.integers(0, 255)), min_size=1, max_size=6))
def test_random_corruption_never_passes_as_a_different_message(edits):
    frame = bytearray(good_frame(9))
    for pos, value in edits:
        frame[pos % len(frame)] = value
    decoder = FrameDecoder()
    msg = decoder.decode(bytes(frame))
    assert (msg is None) == (decoder.counters.dropped == 1)
    if msg is not None:  # only possible if the edits left the frame intact
        assert bytes(frame) == good_frame(9)


def test_signed_frames_need_the_right_key_and_a_fresh_timestamp():
    key, other = bytes(range(32)), bytes(32)
    msg = mod.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)
    signed = FrameEncoder(GCS_SYSID, GCS_COMPID, signing_key=key).pack(msg)
    assert signed[2] & frames.IFLAG_SIGNED and len(signed) == 12 + 9 + 13
    checker = FrameDecoder(signing_key=key)
    assert checker.decode(signed) is not None
    assert checker.decode(signed) is None, "a replay is rejected"
    assert checker.decode(FrameEncoder(GCS_SYSID, GCS_COMPID).pack(msg)) is None, "unsigned is rejected"
    assert checker.decode(FrameEncoder(GCS_SYSID, GCS_COMPID, signing_key=other).pack(msg)) is None, "wrong key"
    assert checker.counters.bad_signature == 3 and checker.counters.frames_ok == 1
    assert FrameDecoder().decode(signed) is not None, "a receiver without a key accepts signed frames"


def test_link_counters_add_and_become_telemetry():
    a = LinkCounters(frames_ok=3, bad_crc=1)
    b = LinkCounters(frames_ok=2, unknown_id=4, resends=1)
    total = a + b
    assert total.frames_ok == 5 and total.dropped == 5
    stats = total.to_link_stats(123)
    back = FrameDecoder().decode(FrameEncoder(1, 1).pack(stats))
    assert (back.time_usec, back.frames_ok, back.bad_crc, back.unknown_id, back.resends) == (123, 5, 1, 4, 1)
