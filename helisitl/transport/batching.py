"""Frames nobody waits on, gathered: :class:`FrameBatcher` puts the per-frame messages of a loop (the
lockstep's copies for the log) on their ``mav/`` key at one sample per span of simulated time instead of
one per frame, so the recorder and any other reader cost the lockstep pair a wake-up per batch only.
:class:`RowBatcher` goes one step further for the frames a loop only logs: it keeps the row of values of each
frame and packs the frames of a whole batch in one compiled call when the batch goes out.
"""

import numpy as np
import zenoh

BATCH_SPAN_US = 100_000  # simulated time gathered into one sample of a FrameBatcher
BATCH_MAX_FRAMES = 24  # ... and at most this many frames (a sender's frames reorder by at most a batch or so)
BATCH_MAX_SEQ = 64  # ... and at most this far in the sender's sequence numbers (FrameBatcher.add)


class FrameBatcher:
    """Frames of one message name gathered into one sample on its ``mav/`` key (back to back:
    :func:`~helisitl.protocol.frames.split_frames`), sent once they span ``span_us`` of simulated
    time, at :meth:`flush` and when the bus closes: the per-frame messages for the recorder and any
    other reader at one sample per ``span_us`` (100 ms by default) of simulated time instead of one
    per frame. A crash loses at most that span. Not thread-safe: one per publishing loop."""

    def __init__(self, put, span_us: int = BATCH_SPAN_US, max_frames: int = BATCH_MAX_FRAMES):
        self._put, self.span_us, self.max_frames = put, span_us, max_frames
        self._parts: list[bytes] = []
        self._first_us = 0
        self.pending = None  # called first at each flush: frames kept elsewhere (a RowBatcher's) go out before

    def add(self, frame: bytes, t_us: int) -> None:
        parts = self._parts
        if not parts:
            self._first_us = t_us
        parts.append(frame)
        # ... or once the sender's 8-bit sequence number ran BATCH_MAX_SEQ past the first frame's: the
        # recorder counts loss from those numbers, which cannot tell a frame later than 128 numbers from
        # a gap (the replies to a hostile burst once made a batch span ~150 numbers, read as 109694 frames lost)
        if (t_us - self._first_us >= self.span_us or len(parts) >= self.max_frames
                or (frame[4] - parts[0][4]) & 0xFF >= BATCH_MAX_SEQ):  # fmt: skip
            self.flush()

    def bound(self, seq: int) -> None:
        """The sender just sent a frame numbered ``seq`` elsewhere: flush if that is BATCH_MAX_SEQ or more
        past the batch's first (a burst of replies between two frames of the batch, e.g. a parameter dump)."""
        if self._parts and (seq - self._parts[0][4]) & 0xFF >= BATCH_MAX_SEQ:
            self.flush()

    def flush(self) -> None:
        if self.pending is not None:
            self.pending()
        if self._parts:
            data = b"".join(self._parts)
            self._parts.clear()
            self.send_now(data)

    def send_now(self, data: bytes) -> None:
        """Frames (back to back) as one sample now, past the gathering."""
        try:
            self._put(data)
        except zenoh.ZError:  # the session is closing: nothing left to send it on
            pass


class RowBatcher:
    """The frames of one or more messages a loop logs each frame, kept as the frame's row of values (a copy of
    the loop's array, its stamp and its sequence numbers, taken at :meth:`add`) and packed a batch at a time
    (:class:`~helisitl.protocol.array_frames.RowFrames`, one compiled call per message and batch) into each
    message's :class:`FrameBatcher`. The batches go out on the same rules as theirs (the span, the frame count,
    the sequence numbers: :meth:`add`, :meth:`bound`), with the same frames; and at each of their flushes (the
    bus's at its close). ``messages``: (RowFrames, FrameBatcher) pairs, numbered in that order each frame;
    ``take_seqs(n)``: the first of the sender's n next sequence numbers."""

    def __init__(self, messages, width: int, take_seqs, span_us: int = BATCH_SPAN_US,
                 max_frames: int = BATCH_MAX_FRAMES):  # fmt: skip
        self._messages, self._take_seqs = tuple(messages), take_seqs
        if any(int(frames.index.max()) >= width for frames, _ in self._messages):  # (compiled code reads them)
            raise ValueError(f"a row of {width} values has no column some message's index names")
        self.span_us, self.max_frames = span_us, max_frames
        self._rows = np.zeros((max_frames, width))
        self._stamps = np.zeros(max_frames, dtype=np.int64)
        self._seqs = np.zeros(max_frames, dtype=np.int64)  # each row's first number (its first message's)
        self._count = self._first_us = self._first_seq = 0
        for _, batcher in self._messages:
            batcher.pending = self.flush

    def add(self, row, t_us: int) -> None:
        """The frames of ``row`` (the loop's values, copied) stamped ``t_us``, numbered now."""
        i = self._count
        seq = self._take_seqs(len(self._messages))
        self._rows[i] = row
        self._stamps[i] = t_us
        self._seqs[i] = seq
        if i == 0:
            self._first_us, self._first_seq = t_us, seq
        self._count = i + 1
        if (self._count >= self.max_frames or t_us - self._first_us >= self.span_us
                or (seq - self._first_seq) & 0xFF >= BATCH_MAX_SEQ):  # fmt: skip
            self.flush()

    def bound(self, seq: int) -> None:
        """As :meth:`FrameBatcher.bound`: a frame numbered ``seq`` went out elsewhere."""
        if self._count and (seq - self._first_seq) & 0xFF >= BATCH_MAX_SEQ:
            self.flush()

    def flush(self) -> None:
        n = self._count
        if not n:
            return
        self._count = 0
        for j, (frames, batcher) in enumerate(self._messages):  # the messages of a row: consecutive numbers
            batcher.send_now(frames.pack(self._rows, n, self._stamps, self._seqs[:n] + j))
