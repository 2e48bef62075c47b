"""The per-frame messages of the lockstep loops packed from an array, in one compiled call.

:class:`ArrayPacker` gives the bytes of a :class:`~helisitl.protocol.frames.FastPacker` (the same frame, the
same sequence numbers) from a float64 array of the payload values in wire order that its user keeps and
refills (``values``: the constant fields set once, the varying ones written each frame from the loop's own
arrays): the values are written as their wire types, trimmed, numbered and checked by
:func:`helisitl.core.frame_bytes.pack_v2` instead of being gathered into a Python tuple for ``struct``
(``bench/state_cpu.py`` measures the loops' CPU per frame). A value that does not fit its wire type is packed
by the FastPacker, which fits and reports it, under the sequence number already taken.
"""

import math

import numpy as np

from helisitl.core import frame_bytes
from helisitl.core.jit import entry
from helisitl.protocol.frames import FastPacker


class ArrayPacker:
    """Frames of one message from :attr:`values` (float64, wire order; integers exact up to 2**53)."""

    def __init__(self, packer: FastPacker):
        codes = packer.wire_codes
        unknown = sorted(set(codes) - set(frame_bytes.STRUCT_TYPES))
        if unknown:
            raise ValueError(f"{packer.name}: no ArrayPacker for wire types {unknown} (text fields)")
        self._packer = packer
        self._types = np.array([frame_bytes.STRUCT_TYPES.index(c) for c in codes], dtype=np.int64)
        self._integers = [i for i, c in enumerate(codes) if c not in "fd"]
        self.values = np.zeros(len(codes))
        size = frame_bytes.HEADER_LEN + sum(frame_bytes.TYPE_SIZES[t] for t in self._types) + 2
        self._buf = np.zeros(size, dtype=np.uint8)
        self._scratch = np.zeros(8, dtype=np.uint8)
        self._msgid, self._extra = packer.cls.id, packer.cls.crc_extra
        self._pack_v2 = entry(frame_bytes.pack_v2, self.values, self._types, self._buf, self._scratch, 0, 0, 0, 0, 0)
        self._source = packer.source  # (an unsigned encoder's, fixed: FastPacker)

    def pack(self, values=None) -> bytes:
        """The frame of :attr:`values` as they are now (``values``, when given, copied there first: the
        ``pack(values)`` of a FastPacker, for a caller that fills :attr:`values` itself and hands them over)."""
        if values is not None and values is not self.values:
            self.values[:] = values
        packer = self._packer
        seq = packer.next_seq()
        sysid, compid = self._source
        n = self._pack_v2(self.values, self._types, self._buf, self._scratch, seq, sysid, compid, self._msgid,
                          self._extra)  # fmt: skip
        if n < 0:  # a value that does not fit: the general packing fits it and says so
            return packer.pack(_python_values(self.values, self._integers), seq)
        return self._buf[:n].tobytes()


class RowFrames:
    """Frames of one message from rows of a loop's own values (a row a frame), packed a batch at a time in one
    compiled call (:func:`helisitl.core.frame_bytes.pack_rows`): ``index`` names, for each payload value in
    wire order, the row's column it is, or -1 for the frame's stamp. The bytes of an :class:`ArrayPacker` filled
    from the same row, under the sequence numbers taken when the row was (a :class:`FastPacker`'s)."""

    def __init__(self, packer: FastPacker, index):
        codes = packer.wire_codes
        if len(index) != len(codes) or set(codes) - set(frame_bytes.STRUCT_TYPES):
            raise ValueError(f"{packer.name}: {len(codes)} wire values (numbers only) for a row index of {len(index)}")
        self._packer, self.index = packer, np.asarray(index, dtype=np.int64)
        self._types = np.array([frame_bytes.STRUCT_TYPES.index(c) for c in codes], dtype=np.int64)
        self._integers = [i for i, c in enumerate(codes) if c not in "fd"]
        self._frame_max = frame_bytes.HEADER_LEN + sum(frame_bytes.TYPE_SIZES[t] for t in self._types) + 2
        self._values, self._scratch = np.zeros(len(codes)), np.zeros(8, dtype=np.uint8)
        self._buf = np.zeros(0, dtype=np.uint8)
        self._msgid, self._extra = packer.cls.id, packer.cls.crc_extra

    def pack(self, rows, count: int, stamps, seqs) -> bytes:
        """The frames of the first ``count`` rows, back to back; row r stamped ``stamps[r]``, numbered ``seqs[r]``."""
        if self._buf.size < count * self._frame_max:
            self._buf = np.zeros(count * self._frame_max, dtype=np.uint8)
        sysid, compid = self._packer.source
        n = frame_bytes.pack_rows(rows, count, stamps, seqs, self.index, self._types, self._buf, self._values,
                                  self._scratch, sysid, compid, self._msgid, self._extra)  # fmt: skip
        if n >= 0:
            return self._buf[:n].tobytes()
        return b"".join(self._one(rows[r], stamps[r], seqs[r]) for r in range(count))  # (a value that does not fit)

    def _one(self, row, stamp: int, seq: int) -> bytes:
        values = np.array([stamp if k < 0 else row[k] for k in self.index], dtype=np.float64)
        sysid, compid = self._packer.source
        n = frame_bytes.pack_v2(values, self._types, self._buf, self._scratch, seq, sysid, compid, self._msgid,
                                self._extra)  # fmt: skip
        if n < 0:  # the general packing fits it and says so
            return self._packer.pack(_python_values(values, self._integers), seq)
        return self._buf[:n].tobytes()


def _python_values(values, integers) -> list:
    """``values`` (float64) as the Python numbers of their wire types: the integer fields' whole values as ints."""
    out = values.tolist()
    for i in integers:
        if math.isfinite(out[i]) and out[i] == int(out[i]):  # whole: the int it stands for (else fitted)
            out[i] = int(out[i])
    return out
