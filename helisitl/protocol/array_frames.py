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

    def pack(self, values=None) -> bytes:
        """The frame of :attr:`values` as they are now (``values``, when given, copied there first: the
        ``pack(values)`` of a FastPacker, for a caller that fills :attr:`values` itself and hands them over)."""
        if values is not None and values is not self.values:
            self.values[:] = values
        packer = self._packer
        seq = packer.next_seq()
        sysid, compid = packer.source
        n = frame_bytes.pack_v2(self.values, self._types, self._buf, self._scratch, seq, sysid, compid, self._msgid,
                                self._extra)  # fmt: skip
        if n < 0:  # a value that does not fit: the general packing fits it and says so
            return packer.pack(self._python_values(), seq)
        return self._buf[:n].tobytes()

    def _python_values(self) -> list:
        out = self.values.tolist()
        for i in self._integers:
            if math.isfinite(out[i]) and out[i] == int(out[i]):  # whole: the int it stands for (else fitted)
                out[i] = int(out[i])
        return out
