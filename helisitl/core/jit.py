"""One switch for the compiled hot path.

Every core function (physics, controller blocks, the in-process loop) is written as scalar
float code that numba compiles to machine code (bench/bench_core.py measures it against
plain CPython and NumPy). ``HELI_NO_JIT=1`` runs the very same functions as plain Python (for
debugging, coverage, or a machine without numba). Compiled and interpreted builds agree
bit for bit (no fastmath, so no reassociation or FMA contraction).
"""

import os

JIT_ENABLED = os.environ.get("HELI_NO_JIT", "") not in ("1", "true", "yes")

if JIT_ENABLED:
    try:
        import numba
    except ImportError:  # pragma: no cover - numba is a declared dependency
        JIT_ENABLED = False


def _source_stamp() -> str:
    """A digest of every module that compiled code may come from: numba's cache checks only the
    timestamp of a function's own file, yet a cached loop holds the (inlined) code of blocks in
    other files, so an edited controller block would silently run its old version."""
    import hashlib
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]  # helisitl/core/jit.py -> the repository
    digest = hashlib.sha1()
    for package in ("helisitl", "autopilot", "simulator"):
        for path in sorted((root / package).rglob("*.py")):
            source = path.read_bytes()
            if b"njit" in source:  # only modules with compiled code can change it
                digest.update(path.name.encode() + source)
    return digest.hexdigest()[:16]


if JIT_ENABLED and not os.environ.get("NUMBA_CACHE_DIR"):
    # one cache directory per source state, in helisitl/core/__pycache__ (numba keeps its own layout inside)
    numba.config.CACHE_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "__pycache__",
                                          f"numba-{_source_stamp()}")  # fmt: skip

if JIT_ENABLED:

    def njit(fn):
        """Compile ``fn`` in nopython mode, cached on disk next to its module.

        ``inline="always"`` inlines every compiled callee into its caller at numba's IR level:
        without it each block is a real call that passes the ~100 flattened fields of the gains
        and plant tuples and increments/decrements the reference counts of their arrays, which
        cost a third of a closed-loop step (bench/profile_core.py). Same floats either way."""
        return numba.njit(cache=True, nogil=True, inline="always")(fn)

else:

    def njit(fn):
        return fn


def entry(fn, *args):
    """``fn`` (an :func:`njit` function) for the types of ``args`` with numba's per-call type resolution skipped:
    the compiled version's own entry point, compiled (or loaded from the cache) now. The dispatcher types every
    argument at every call: ~1 us for a few arrays, ~4 us for a tuple of 99 gains, more for the plant's (this
    machine; bench/state_cpu.py). Only for a hot call whose arguments keep these types (the loop's own buffers):
    the entry point refuses an array of another dtype (TypeError) but trusts its dimensions and layout. ``fn``
    itself when nothing is compiled (HELI_NO_JIT)."""
    if not JIT_ENABLED or not hasattr(fn, "compile"):
        return fn
    signature = tuple(numba.typeof(a) for a in args)
    fn.compile(signature)
    return fn.overloads[signature].entry_point
