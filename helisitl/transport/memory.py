"""Giving back the memory a backlog took: glibc's ``malloc_trim``, at most once per :data:`TRIM_EVERY_S`; and a
fixed mmap threshold (:func:`fix_mmap_threshold`), so that large buffers do not fragment the heap.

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
M_MMAP_THRESHOLD = -3  # glibc's mallopt parameter (malloc.h)
MMAP_THRESHOLD = 256 * 1024  # bytes: blocks this large or larger are mmap'd, and go back to the system when freed


def fix_mmap_threshold(threshold: int = MMAP_THRESHOLD) -> bool:
    """Fix glibc's mmap threshold (``mallopt(M_MMAP_THRESHOLD)``), which it otherwise raises, up to 32 MB, to the
    size of every mmap'd block freed: after that, a writer's chunk buffers (the recorder's MCAP chunks and their
    compression, a few MB each, allocated and freed all run long) come from the heap's arenas, where they
    fragment it and the process's RSS wanders (the recorder: 104-111 MB over a soak hour, no object held).
    Fixed, such blocks are mmap'd and unmapped when freed. True when set (glibc)."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return bool(mallopt(M_MMAP_THRESHOLD, int(threshold)))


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
