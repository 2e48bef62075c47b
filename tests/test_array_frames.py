"""The per-frame messages packed from an array in compiled code (helisitl/protocol/array_frames.py,
helisitl/core/frame_bytes.py) are FastPacker's bytes, sequence numbers included; a value that does not fit is
fitted and reported as FastPacker does."""

import math
import random

import numpy as np
import pytest

from helisitl.core import frame_bytes
from helisitl.protocol import codec
from helisitl.protocol.array_frames import ArrayPacker, RowFrames
from helisitl.protocol.frames import FrameDecoder, FrameEncoder, LinkCounters

HOT = ("ODOMETRY", "HELI_CTRL_POS", "HELI_CTRL_ATT", "HIL_ACTUATOR_CONTROLS", "HELI_SIM_TRUTH", "SYSTEM_TIME")
ROUNDS_TO_INF = float.fromhex("0x1.ffffffp+127")  # the first double struct's float32 packing refuses
ODD_FLOATS = (0.0, -0.0, math.nan, math.inf, -math.inf, 1e-45, -1e-40, 3.4028234e38, -3.4028235e38, 1.0 / 3, 1e-300,
              ROUNDS_TO_INF, -ROUNDS_TO_INF, math.nextafter(ROUNDS_TO_INF, 0.0))  # fmt: skip


def _pair(name, sysid=7, compid=1):
    """An ArrayPacker and a FastPacker of one message on two encoders with the same ids."""
    fitted_a, fitted_f = [], []
    a = ArrayPacker(FrameEncoder(sysid, compid, on_fitted=lambda *x: fitted_a.append(x)).packer(name))
    f = FrameEncoder(sysid, compid, on_fitted=lambda *x: fitted_f.append(x)).packer(name)
    return a, f, fitted_a, fitted_f


def _values(codes, rng):
    """Random wire-order values for ``codes``: floats with the odd ones, integers in range, many zeros."""
    ranges = {"Q": (0, 2**53), "q": (-(2**53), 2**53), "I": (0, 2**32 - 1), "i": (-(2**31), 2**31 - 1),
              "H": (0, 65535), "h": (-32768, 32767), "B": (0, 255), "b": (-128, 127)}  # fmt: skip
    out = []
    for c in codes:
        if rng.random() < 0.3:
            out.append(0 if c in ranges else 0.0)  # trailing zeros get trimmed: test the trim
        elif c in ranges:
            out.append(rng.randint(*ranges[c]))
        elif rng.random() < 0.3:
            out.append(rng.choice(ODD_FLOATS))
        else:
            out.append(rng.uniform(-1e6, 1e6))
    return out


@pytest.mark.parametrize("name", HOT)
def test_the_bytes_and_sequence_numbers_are_fastpackers(name):
    rng = random.Random(name)
    a, f, _, _ = _pair(name)
    for k in range(600):  # past a wrap of the 8-bit sequence number
        values = _values(f.wire_codes, rng)
        if k % 50 == 0:
            values = [0] * len(values)  # all zero: one payload byte stays
        a.values[:] = values
        assert a.pack() == f.pack(values), (k, values)


def test_the_frames_decode_as_sent():
    a, _, _, _ = _pair("HIL_ACTUATOR_CONTROLS")
    a.values[:] = codec.actuator_controls_values(123_456, [0.5, -0.25, 0.125, 1.0] + [0.0] * 12, True)
    msg = FrameDecoder(LinkCounters()).decode(a.pack())
    assert msg.time_usec == 123_456 and list(msg.controls[:4]) == [0.5, -0.25, 0.125, 1.0]
    assert msg.get_srcSystem() == 7 and msg.get_seq() == 0


@pytest.mark.parametrize("bad", [1e39, -1e300, ROUNDS_TO_INF])
def test_a_float_beyond_float32_is_fitted_and_reported_as_fastpacker_does(bad):
    a, f, fitted_a, fitted_f = _pair("HELI_SIM_TRUTH")
    values = [5_000] + [0.5] * 12
    values[3] = bad
    a.values[:] = values
    assert a.pack() == f.pack(values)
    assert fitted_a == fitted_f and fitted_a  # said, naming the field
    a.values[:] = [6_000] + [0.25] * 12  # and the next frame packs the fast way, numbered on
    assert a.pack() == f.pack([6_000] + [0.25] * 12)


@pytest.mark.parametrize("bad", [-1.0, 2.0**53 + 2, 0.5, math.nan])
def test_an_integer_that_does_not_fit_takes_the_general_packing(bad):
    values = np.array([bad, 1.0])
    types = np.array([frame_bytes.U64, frame_bytes.F32])
    buf, scratch = np.zeros(24, np.uint8), np.zeros(8, np.uint8)
    assert frame_bytes.pack_v2(values, types, buf, scratch, 0, 1, 1, 2, 137) == -1
    a, f, fitted_a, fitted_f = _pair("SYSTEM_TIME")
    a.values[:] = [bad, 0]
    whole = math.isfinite(bad) and bad == int(bad)
    assert a.pack() == f.pack([int(bad) if whole else bad, 0]) and fitted_a == fitted_f


def test_text_messages_have_no_array_packer():
    with pytest.raises(ValueError, match="text"):
        ArrayPacker(FrameEncoder(1, 1).packer("STATUSTEXT"))


def test_the_codec_fills_the_arrays_as_its_value_tuples():
    rng = np.random.default_rng(3)
    f, controls = rng.normal(size=13), rng.normal(size=16)
    cases = [("ODOMETRY", codec.odometry_into, (f,), codec.odometry_values(77, f)),
             ("HIL_ACTUATOR_CONTROLS", codec.actuator_controls_into, (controls, True),
              codec.actuator_controls_values(77, controls, True))]  # fmt: skip
    for name, into, args, expected in cases:
        a, f_packer, _, _ = _pair(name)
        a.values[:] = codec.odometry_values(0, np.zeros(13)) if name == "ODOMETRY" else 0.0
        into(a.values, 77, *args)
        np.testing.assert_array_equal(a.values, np.array(expected, dtype=float), err_msg=name)
        assert a.pack() == f_packer.pack(expected), name


ROW_MESSAGES = {"HELI_CTRL_POS": codec.ctrl_pos_index(3, 60), "HELI_CTRL_ATT": codec.ctrl_att_index(5),
                "HELI_SIM_TRUTH": codec.SIM_TRUTH_INDEX}  # fmt: skip


def _row_values(name, row, stamp):
    """The wire-order values of ``name`` the codec gives for a row (as ROW_MESSAGES index it) stamped ``stamp``."""
    if name == "HELI_CTRL_POS":
        return codec.ctrl_pos_values(stamp, row[3:], row[60])
    if name == "HELI_CTRL_ATT":
        return codec.ctrl_att_values(stamp, row[5:])
    return codec.sim_truth_values(stamp, row)


def test_row_frames_are_fastpackers_frames_of_each_row_with_its_stamp_and_number():
    rng = random.Random(11)
    for name, index in ROW_MESSAGES.items():
        f = FrameEncoder(7, 1).packer(name)
        rows = RowFrames(FrameEncoder(7, 1).packer(name), index)
        for count in (1, 5, 24):
            table = np.array([[rng.choice(ODD_FLOATS) if rng.random() < 0.2 else rng.gauss(0, 1e3) for _ in range(90)]
                              for _ in range(count)])  # fmt: skip
            table[np.abs(table) == ROUNDS_TO_INF] = 1.0  # (beyond float32: the next test)
            stamps = np.array([rng.randint(0, 2**40) for _ in range(count)], dtype=np.int64)
            seqs = np.array([rng.randint(0, 600) for _ in range(count)], dtype=np.int64)  # (taken mod 256)
            expected = b"".join(f.pack(_row_values(name, table[r], int(stamps[r])), int(seqs[r]) & 0xFF)
                                for r in range(count))  # fmt: skip
            assert rows.pack(table, count, stamps, seqs) == expected, (name, count)


def test_a_row_value_beyond_its_wire_type_packs_the_general_way_fitted_and_reported():
    fitted_r, fitted_f = [], []
    rows = RowFrames(FrameEncoder(7, 1, on_fitted=lambda *x: fitted_r.append(x)).packer("HELI_SIM_TRUTH"),
                     codec.SIM_TRUTH_INDEX)  # fmt: skip
    f = FrameEncoder(7, 1, on_fitted=lambda *x: fitted_f.append(x)).packer("HELI_SIM_TRUTH")
    table = np.arange(36, dtype=float).reshape(3, 12)
    table[1, 4] = 1e39  # beyond float32 in the second row only
    stamps, seqs = np.array([10, 20, 30]), np.array([1, 2, 3])
    expected = b"".join(f.pack(codec.sim_truth_values(int(stamps[r]), table[r]), r + 1) for r in range(3))
    assert rows.pack(table, 3, stamps, seqs) == expected
    assert fitted_r == fitted_f and len(fitted_r) == 1


def test_a_row_batcher_sends_the_frames_and_batches_of_a_frame_batcher_per_message():
    """The frames of rows kept and packed at the flush are those packed frame by frame, in the same samples."""
    from helisitl.transport.batching import FrameBatcher, RowBatcher

    rng = np.random.default_rng(5)
    sent_rows, sent_frames = [], []
    enc_r, enc_f = FrameEncoder(7, 1), FrameEncoder(7, 1)
    names = [("HELI_CTRL_POS", codec.ctrl_pos_index(3, 60)), ("HELI_CTRL_ATT", codec.ctrl_att_index(5))]
    kept = [FrameBatcher(lambda d, n=n: sent_rows.append((n, d))) for n, _ in names]
    rows = RowBatcher([(RowFrames(enc_r.packer(n), i), b) for (n, i), b in zip(names, kept, strict=True)], 90,
                      enc_r.packer("HELI_CTRL_POS").next_seq)  # fmt: skip
    direct = [FrameBatcher(lambda d, n=n: sent_frames.append((n, d))) for n, _ in names]
    pos_f, att_f = enc_f.packer("HELI_CTRL_POS"), enc_f.packer("HELI_CTRL_ATT")
    for k in range(200):
        out, t_us = rng.normal(size=90), k * 4000
        rows.add(out, t_us)
        direct[0].add(pos_f.pack(codec.ctrl_pos_values(t_us, out[3:], out[60])), t_us)
        direct[1].add(att_f.pack(codec.ctrl_att_values(t_us, out[5:])), t_us)
        if k % 37 == 36:  # a burst sent elsewhere in between: both bound their batches the same way
            for _ in range(70):
                seq = enc_r.packer("HEARTBEAT").next_seq()
                enc_f.packer("HEARTBEAT").next_seq()
                rows.bound(seq)
                for d in direct:
                    d.bound(seq)
    kept[1].flush()  # a flush of any of its batchers (the bus's at its close) sends what the rows hold
    for d in direct:
        d.flush()
    assert sent_rows == sent_frames and len(sent_rows) > 16


def test_a_row_batcher_refuses_an_index_beyond_its_rows():
    from helisitl.transport.batching import FrameBatcher, RowBatcher

    frames = RowFrames(FrameEncoder(7, 1).packer("HELI_CTRL_ATT"), codec.ctrl_att_index(5))
    with pytest.raises(ValueError, match="no column"):
        RowBatcher([(frames, FrameBatcher(lambda d: None))], 40, lambda n: 0)  # the index reaches column 49
