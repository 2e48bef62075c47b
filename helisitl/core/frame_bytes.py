"""MAVLink 2 frames written by compiled code: the per-frame messages of the lockstep loops.

A frame's payload values (wire order, arrays flattened, as float64: integers up to 2**53 are exact) are written
as their wire types into a byte buffer, the payload's trailing zeros trimmed, the header and the CRC-16/MCRF4XX
added: the bytes :class:`helisitl.protocol.frames.FastPacker` packs with ``struct`` and fastcrc, in one compiled
call instead of building a tuple of the values in Python (:class:`helisitl.protocol.array_frames.ArrayPacker`).
A value that does not fit its wire type (a finite float beyond float32, an integer out of range or not whole)
is not written: the call returns -1 and the caller packs the values the general way, which fits and reports
them. No MAVLink here: the message's id, CRC seed and wire types come from the caller (the protocol layer reads
them from the dialect).
"""

import math

import numpy as np

from .jit import njit

# the wire type of each payload value, as ``struct`` names them: Q q d I i f H h B b
U64, I64, F64, U32, I32, F32, U16, I16, U8, I8 = range(10)
TYPE_SIZES = (8, 8, 8, 4, 4, 4, 2, 2, 1, 1)
STRUCT_TYPES = "QqdIifHhBb"  # TYPE_SIZES' order
F32_ROUNDS_TO_INF = float.fromhex("0x1.ffffffp+127")  # half an ulp above float32's largest: from here it rounds to inf
HEADER_LEN = 10  # magic, length, flags, flags, sequence, system, component, 3 bytes of message id
MAGIC = 0xFD
_WHOLE = 2.0**53  # the 64-bit integers written here: those a float64 holds exactly (a larger one packs the slow way)
_INT_RANGES = ((0.0, _WHOLE), (-_WHOLE, _WHOLE), (0.0, 0.0), (0.0, 4294967295.0), (-2147483648.0, 2147483647.0),
               (0.0, 0.0), (0.0, 65535.0), (-32768.0, 32767.0), (0.0, 255.0), (-128.0, 127.0))  # fmt: skip
INT_LOW = np.array([r[0] for r in _INT_RANGES])
INT_HIGH = np.array([r[1] for r in _INT_RANGES])


@njit
def crc_mcrf4xx(buf, start, end, extra):
    """MAVLink's CRC over ``buf[start:end]`` then the message's seed byte ``extra``."""
    crc = 0xFFFF
    for i in range(start, end + 1):
        b = int(buf[i]) if i < end else extra
        tmp = (b ^ (crc & 0xFF)) & 0xFF
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return crc


@njit
def pack_v2(values, types, buf, scratch, seq, sysid, compid, msgid, extra):
    """Write the MAVLink 2 frame of ``values`` (wire order, their ``types``) into ``buf``: its length, or -1 when
    a value does not fit (nothing else then holds). ``scratch``: 8 bytes to reinterpret floats through."""
    f32 = scratch[:4].view(np.float32)
    f64 = scratch.view(np.float64)
    o = HEADER_LEN
    for i in range(values.shape[0]):
        v = values[i]
        t = types[i]
        if t == F32:
            if abs(v) >= F32_ROUNDS_TO_INF and not math.isinf(v):
                return -1  # beyond float32: struct refuses it too
            f32[0] = v
            for k in range(4):
                buf[o + k] = scratch[k]
            o += 4
        elif t == F64:
            f64[0] = v
            for k in range(8):
                buf[o + k] = scratch[k]
            o += 8
        else:
            if not (INT_LOW[t] <= v <= INT_HIGH[t]) or v != math.floor(v):
                return -1
            iv = int(v)
            for k in range(TYPE_SIZES[t]):
                buf[o + k] = (iv >> (8 * k)) & 0xFF
            o += TYPE_SIZES[t]
    end = o
    while end > HEADER_LEN + 1 and buf[end - 1] == 0:  # MAVLink 2 trims the payload's trailing zeros (not its first)
        end -= 1
    buf[0] = MAGIC
    buf[1] = end - HEADER_LEN
    buf[2] = 0
    buf[3] = 0
    buf[4] = seq
    buf[5] = sysid
    buf[6] = compid
    buf[7] = msgid & 0xFF
    buf[8] = (msgid >> 8) & 0xFF
    buf[9] = (msgid >> 16) & 0xFF
    crc = crc_mcrf4xx(buf, 1, end, extra)
    buf[end] = crc & 0xFF
    buf[end + 1] = crc >> 8
    return end + 2


@njit
def pack_rows(rows, count, stamps, seqs, index, types, buf, values, scratch, sysid, compid, msgid, extra):
    """The frames of one message for the first ``count`` rows of ``rows``, back to back into ``buf``: row r's
    payload values are ``rows[r, index[j]]``, or its stamp ``stamps[r]`` where ``index[j]`` is -1, numbered
    ``seqs[r]``. Returns the bytes written, or -1 - r when a value of row r does not fit (see :func:`pack_v2`).
    ``values``: a scratch row of ``index``'s length."""
    o = 0
    for r in range(count):
        for j in range(index.shape[0]):
            k = index[j]
            values[j] = stamps[r] if k < 0 else rows[r, k]
        n = pack_v2(values, types, buf[o:], scratch, seqs[r] & 0xFF, sysid, compid, msgid, extra)
        if n < 0:
            return -1 - r
        o += n
    return o
