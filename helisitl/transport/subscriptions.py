"""What a subscriber reads off the bus: raw frames (:class:`FrameSubscription`, for relays and the
recorder), decoded messages (:class:`Subscription`), the payload values of one message type
(:class:`ValueSubscription`, the lockstep loop's hot receive) and liveliness events (:class:`PeerWatch`).

Decoding subscriptions check every frame (CRC, and the signature when the bus signs) and count what they
refuse in their :class:`~helisitl.protocol.frames.LinkCounters`; one bad frame never costs a good one.
"""

import collections
import dataclasses
import struct
import time

import zenoh

from helisitl.protocol import dialect
from helisitl.protocol.frames import (
    CRC_LEN,
    HEADER_V2,
    SIGNATURE_LEN,
    FastReader,
    FrameDecoder,
    LinkCounters,
    frame_length,
    split_frames,
)
from helisitl.transport.inbox import Inbox


@dataclasses.dataclass(frozen=True)
class BusFrame:
    """A raw frame as it came off the bus."""

    key: str
    name: str
    sysid: int
    compid: int
    frame: bytes
    attachment: bytes | None


@dataclasses.dataclass(frozen=True)
class Peer:
    sysid: int
    compid: int
    name: str

    @classmethod
    def from_key(cls, key: str) -> "Peer | None":
        """The peer a liveliness key names, None for a key that does not fit the layout (anyone can
        declare a token: ``heli/<run>/alive/x/1/evil`` must not end a watcher)."""
        # heli/<run>/alive/<sysid>/<compid>/<name>
        parts = key.split("/")
        if len(parts) != 6:
            return None
        try:
            sysid, compid = int(parts[3]), int(parts[4])
        except ValueError:
            return None
        if not (0 <= sysid <= 255 and 0 <= compid <= 255):
            return None
        return cls(sysid, compid, parts[5])


@dataclasses.dataclass(frozen=True)
class PeerEvent:
    peer: Peer
    alive: bool


class _OverInbox:
    """``close()`` and ``with`` of the subscriptions: each reads one :class:`Inbox`."""

    _inbox: Inbox

    def close(self):
        self._inbox.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class FrameSubscription(_OverInbox):
    """Raw frames of the keys matching a pattern, in arrival order, undecoded."""

    def __init__(self, inbox: Inbox):
        self._inbox = inbox

    @staticmethod
    def _to_frame(sample) -> BusFrame:
        key = str(sample.key_expr)
        parts = key.split("/")
        attachment = sample.attachment
        try:
            sysid, compid = int(parts[2]), int(parts[3])
        except (IndexError, ValueError):
            sysid = compid = -1
        return BusFrame(
            key,
            parts[-1],
            sysid,
            compid,
            sample.payload.to_bytes(),
            None if attachment is None else attachment.to_bytes(),
        )

    def recv(self, timeout: float | None = None) -> BusFrame | None:
        sample = self._inbox.get(timeout)
        return None if sample is None else self._to_frame(sample)

    def try_recv(self) -> BusFrame | None:
        sample = self._inbox.try_get()
        return None if sample is None else self._to_frame(sample)

    def drain_raw(self, limit: int = 1 << 30, *, relayed: bool = False) -> list[tuple]:
        """``(key, payload)`` of every sample waiting now (at most ``limit``): the cheap
        path for bulk consumers such as the recorder. ``relayed=True`` adds a third item, whether
        the sample carries an attachment (the bridge tags what it relays from UDP)."""
        out = []
        get = self._inbox.try_get
        if relayed:
            while len(out) < limit and (sample := get()) is not None:
                out.append((str(sample.key_expr), sample.payload.to_bytes(), sample.attachment is not None))
            return out
        while len(out) < limit and (sample := get()) is not None:
            out.append((str(sample.key_expr), sample.payload.to_bytes()))
        return out


class Subscription(_OverInbox):
    """Decoded MAVLink messages of the keys matching a pattern, in arrival order.

    Frames that do not decode are dropped and counted in ``counters``; ``recv`` then
    goes on to the next frame, so one bad frame never costs a good one. A sample of several
    frames (a :class:`~helisitl.transport.batching.FrameBatcher`'s) gives each of its messages in turn.
    """

    def __init__(
        self, inbox: Inbox, counters: LinkCounters, signing_key: bytes | None = None, names: frozenset | None = None
    ):
        self._inbox = inbox
        self.counters = counters
        self._decoder = FrameDecoder(counters, signing_key=signing_key)
        self._pending: collections.deque = collections.deque()
        self._names = names  # message names taken (by the key's last chunk, before decoding); None: all
        self.skipped = 0  # samples of other names, dropped undecoded

    def _next_sample(self, get):
        """The next sample ``get()`` gives whose key names a message taken, or None."""
        names = self._names
        while (sample := get()) is not None and names is not None:
            if str(sample.key_expr).rsplit("/", 1)[-1] in names:
                return sample
            self.skipped += 1
        return sample

    def _decode(self, payload: bytes):
        """The first good message of a sample (the others wait in ``_pending``), or None."""
        frames = split_frames(payload)
        if len(frames) == 1:
            return self._decoder.decode(payload)
        last = frames[-1]
        if frame_length(last) != len(last):  # a sample is whole frames, or it is dropped whole
            self.counters.bad_length += 1
            return None
        for frame in frames:
            msg = self._decoder.decode(frame)
            if msg is not None:
                self._pending.append(msg)
        return self._pending.popleft() if self._pending else None

    def recv(self, timeout: float | None = None):
        """The next message, waiting up to ``timeout`` seconds (None: forever); None on timeout."""
        if self._pending:
            return self._pending.popleft()
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
            sample = self._inbox.get(remaining)
            if sample is None:
                return None
            if self._names is not None and str(sample.key_expr).rsplit("/", 1)[-1] not in self._names:
                self.skipped += 1
                continue
            msg = self._decode(sample.payload.to_bytes())
            if msg is not None:
                return msg
            if remaining == 0.0:
                return None

    def wait(self, timeout: float):
        """Like :meth:`recv`, but blocking inside zenoh in this thread (the cheap path for the
        lockstep loop: one hand-off per message). Not interruptible by Ctrl-C before ``timeout``."""
        if self._pending:
            return self._pending.popleft()
        deadline = time.monotonic() + timeout
        while True:
            sample = self._inbox.wait(max(0.0, deadline - time.monotonic()))
            if sample is None:
                return None
            if self._names is not None and str(sample.key_expr).rsplit("/", 1)[-1] not in self._names:
                self.skipped += 1
                continue
            msg = self._decode(sample.payload.to_bytes())
            if msg is not None:
                return msg

    def try_recv(self):
        """The next message if one is waiting, else None (bad frames are skipped)."""
        if self._pending:
            return self._pending.popleft()
        while True:
            sample = self._next_sample(self._inbox.try_get)
            if sample is None:
                return None
            msg = self._decode(sample.payload.to_bytes())
            if msg is not None:
                return msg

    def drain(self, limit: int = 1 << 30) -> list:
        """Every message waiting now (at most ``limit``), without blocking."""
        out = []
        while len(out) < limit and (msg := self.try_recv()) is not None:
            out.append(msg)
        return out


class SignedReader:
    """:class:`FastReader`'s values from signed frames: the decoder's checks (CRC, signature, replay),
    then the payload unpacked, for a message type."""

    def __init__(self, name: str, counters: LinkCounters, key: bytes):
        cls = getattr(dialect.load(), f"MAVLink_{name.lower()}_message")
        self._id, self._struct = cls.id, struct.Struct(cls.unpacker.format)
        self._checker = FrameDecoder(counters, signing_key=key)
        self.counters = counters

    def read(self, frame) -> tuple | None:
        msgid = self._checker.validate(frame)
        if msgid is None:
            return None
        if msgid != self._id:
            self.counters.unknown_id += 1
            return None
        payload = frame[HEADER_V2 : len(frame) - CRC_LEN - SIGNATURE_LEN]
        size = self._struct.size
        if len(payload) < size:
            payload = payload + bytes(size - len(payload))  # MAVLink 2 trimmed trailing zeros
        return self._struct.unpack_from(payload)


class ValueSubscription(_OverInbox):
    """The payload values (wire order, arrays flattened) of one message type, checked like
    :class:`Subscription` but without building message objects: the hot receive of the lockstep loop."""

    def __init__(self, inbox: Inbox, name: str, counters: LinkCounters, signing_key: bytes | None = None):
        self._inbox = inbox
        self.counters = counters
        self._reader = FastReader(name, counters) if signing_key is None else SignedReader(name, counters, signing_key)

    def wait(self, timeout: float) -> tuple | None:
        """The next message's values, blocking inside zenoh up to ``timeout`` s; None on timeout."""
        deadline = time.monotonic() + timeout
        while True:
            sample = self._inbox.wait(max(0.0, deadline - time.monotonic()))
            if sample is None:
                return None
            values = self._reader.read(sample.payload.to_bytes())
            if values is not None:
                return values

    def try_recv(self) -> tuple | None:
        while (sample := self._inbox.try_get()) is not None:
            values = self._reader.read(sample.payload.to_bytes())
            if values is not None:
                return values
        return None

    try_recv_more = try_recv  # (EitherValues: after a state was taken; here the same look)


class PeerWatch(_OverInbox):
    """Liveliness events of a run's processes: alive when a token appears, not when it goes."""

    def __init__(self, inbox: Inbox):
        self._inbox = inbox
        self.malformed = 0  # tokens whose key does not name a peer: skipped

    def recv(self, timeout: float | None = None) -> PeerEvent | None:
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
            sample = self._inbox.get(remaining)
            if sample is None:
                return None
            peer = Peer.from_key(str(sample.key_expr))
            if peer is not None:
                return PeerEvent(peer, sample.kind == zenoh.SampleKind.PUT)
            self.malformed += 1
            if remaining == 0.0:
                return None

    def first_alive(self, timeout: float) -> Peer | None:
        """The first peer to be alive (already alive ones come first) within ``timeout`` s, else None."""
        deadline = time.monotonic() + timeout
        while (remaining := deadline - time.monotonic()) > 0:
            event = self.recv(remaining)
            if event is None:
                return None
            if event.alive:
                return event.peer
        return None


def alive_peers(replies) -> list[Peer]:
    """The peers named by the replies of a liveliness query, each once, in (sysid, compid, name) order."""
    found = {peer for reply in replies if reply.ok is not None and (peer := Peer.from_key(str(reply.ok.key_expr)))}
    return sorted(found, key=lambda p: (p.sysid, p.compid, p.name))
