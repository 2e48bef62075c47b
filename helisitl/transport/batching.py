"""Frames nobody waits on, gathered: :class:`FrameBatcher` puts the per-frame messages of a loop (the
lockstep's copies for the log) on their ``mav/`` key at one sample per span of simulated time instead of
one per frame, so the recorder and any other reader cost the lockstep pair a wake-up per batch only.
"""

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
        if self._parts:
            data = b"".join(self._parts)
            self._parts.clear()
            try:
                self._put(data)
            except zenoh.ZError:  # the session is closing: nothing left to send it on
                pass
