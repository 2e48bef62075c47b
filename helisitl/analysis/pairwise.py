"""numpy's sum of a float64 array, fed in pieces: the same bits as ``np.add.reduce`` of the whole array.

numpy adds a contiguous float64 array pairwise: a run of at most 128 values in eight interleaved partial sums
(the leaf, which ``np.add.reduce`` of that run computes itself), a longer one split in two at half its length
rounded down to a multiple of 8, each half summed so and the two added. The tree depends only on the count, so
given the count up front the values can come in any pieces: :class:`PairwiseSum` walks the tree as they come,
holding at most a leaf of values and one partial sum per level (about 20 for a billion values). A mean, an RMS
of a long log's series, streamed, is then equal bit for bit to the one numpy takes of the whole series
(tests/test_streamed_metrics.py checks it against numpy for many counts and piece sizes).
"""

from __future__ import annotations

import numpy as np

BLOCK = 128  # numpy's PW_BLOCKSIZE: a run this long or shorter is one leaf


def _plan(n: int):
    """The tree of ``n`` values in post-order: ("leaf", length) and ("add", 0) steps."""
    if n <= BLOCK:
        yield "leaf", n
        return
    half = n // 2
    half -= half % 8
    yield from _plan(half)
    yield from _plan(n - half)
    yield "add", 0


class PairwiseSum:
    """The pairwise sum of exactly ``count`` float64 values, given in pieces by :meth:`add`."""

    def __init__(self, count: int):
        self.count = count
        self._steps = _plan(count)
        self._step = next(self._steps) if count else None
        self._pending = np.empty(0)
        self._stack: list = []
        self._seen = 0

    def add(self, values) -> None:
        values = np.ascontiguousarray(values, dtype=np.float64).ravel()
        self._seen += values.size
        if self._seen > self.count:
            raise ValueError(f"PairwiseSum of {self.count} values was given {self._seen}")
        self._pending = np.concatenate((self._pending, values)) if self._pending.size else values
        self._run()

    def _run(self) -> None:
        used = 0
        while self._step is not None:
            kind, length = self._step
            if kind == "leaf":
                if self._pending.size - used < length:
                    break
                self._stack.append(np.add.reduce(self._pending[used : used + length]))
                used += length
            else:
                right = self._stack.pop()
                self._stack.append(self._stack.pop() + right)
            self._step = next(self._steps, None)
        self._pending = self._pending[used:].copy() if used else self._pending

    @property
    def total(self) -> np.float64:
        """The sum (0.0 for no values); ValueError before all ``count`` values have come."""
        if self._seen != self.count:
            raise ValueError(f"PairwiseSum of {self.count} values has {self._seen}")
        return self._stack[0] if self._stack else np.float64(0.0)

    def mean(self) -> np.float64:
        """``np.mean`` of the values: their sum over their count."""
        return self.total / self.count
