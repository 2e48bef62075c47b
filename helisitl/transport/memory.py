"""Giving back the memory a backlog took: glibc's ``malloc_trim``, at most once per :data:`TRIM_EVERY_S`.

A long-lived reader of the bus (the recorder, a ground station left attached for hours) grows after a backlog
on a loaded machine without holding more Python objects: zenoh's receive buffers and the samples queued for it
took memory that glibc kept after they were freed (its arenas grow, seldom shrink: the free space of the
recorder's main arena went 1.7 -> 7.2 MB in a 9-minute soak, a station grew ~20 MB in a soak hour).
``malloc_trim(0)`` returns the free pages of every arena to the system; it costs ~1 ms here. A no-op where the C
library has none (not glibc). Here, in the transport, because the recorder and the ground clients both use it."""

from __future__ import annotations

import ctypes
import ctypes.util
import time

TRIM_EVERY_S = 30.0


def _malloc_trim():
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        trim = libc.malloc_trim
    except (OSError, AttributeError):
        return None
    trim.argtypes, trim.restype = [ctypes.c_size_t], ctypes.c_int
    return trim


_TRIM = _malloc_trim()


class Trimmer:
    """Calls ``malloc_trim(0)`` when asked (:meth:`maybe`) if :data:`TRIM_EVERY_S` wall seconds have passed."""

    def __init__(self, every_s: float = TRIM_EVERY_S):
        self.every_s = every_s
        self._next = time.monotonic() + every_s
        self.trims = 0

    def maybe(self) -> bool:
        now = time.monotonic()
        if _TRIM is None or now < self._next:
            return False
        self._next = now + self.every_s
        _TRIM(0)
        self.trims += 1
        return True
