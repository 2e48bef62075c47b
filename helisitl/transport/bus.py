"""The zenoh bus between the processes of a run, carrying MAVLink 2 frames: :class:`Bus`, one process's
connection, and :class:`BusLogHandler`. This module is the transport's facade: the names its callers use
(``__all__``) are importable from here.

The parts, one concern each: :mod:`~helisitl.transport.keys` (the key scheme: a subscriber picks
messages by name and source from the key alone), :mod:`~helisitl.transport.config` (:class:`BusConfig`,
the topology, endpoints, command-line options), :mod:`~helisitl.transport.signing` (MAVLink 2 signing),
:mod:`~helisitl.transport.inbox` (receiving with a timeout), :mod:`~helisitl.transport.subscriptions`
(raw, decoded, value and liveliness subscriptions), :mod:`~helisitl.transport.batching` (frames gathered
for the log), :mod:`~helisitl.transport.lockstep` (the lockstep line and its two ends),
:mod:`~helisitl.transport.local_line` (the lockstep line over a local socket, when both ends share a host),
:mod:`~helisitl.transport.local_ends` (a bus's end of it) and :mod:`~helisitl.transport.hooks` (test hooks).

The lockstep line is chosen by the requesting end (the simulator, :meth:`Bus.connect_local_line`): the
answering end (the autopilot, :meth:`Bus.serve_local_line`) listens on a local socket and on zenoh at once,
and answers on the line the state came from. ``BusConfig.line`` (``--line``) says ``auto`` (local when the
announcement names this host and the socket connects, else zenoh), ``local`` or ``zenoh``.

Flow control (docs/ARCHITECTURE.md, "Flow control"): publishers use zenoh's DROP, so a peer that stops
reading never blocks the control loop's publisher, and its loss is counted, never silent (the lockstep's
re-sends, the recorder's sequence gaps). A name in :attr:`Bus.blocking` waits instead (zenoh BLOCK, which
cuts a stalled peer off after 5 s). Subscribers hold at most ``capacity`` samples.

zenoh must be closed explicitly or the process may hang at exit, so :class:`Bus` is a context manager
that always closes its session (and any bus left open is closed at exit).
"""

import atexit
import functools
import json
import logging
import threading
import time
import weakref

import zenoh

from helisitl.protocol.frames import FrameEncoder, LinkCounters
from helisitl.transport import hooks
from helisitl.transport.batching import BATCH_MAX_FRAMES, BATCH_MAX_SEQ, BATCH_SPAN_US, FrameBatcher
from helisitl.transport.config import (
    DROP_WAIT_US,
    QUEUE_BATCHES,
    BusConfig,
    add_bus_arguments,
    config_from_args,
    free_tcp_port,
    is_loopback,
    loopback,
)
from helisitl.transport.inbox import DEFAULT_CAPACITY, WAKE, Inbox, MergedInbox, Waker
from helisitl.transport.keys import (
    ENCODING,
    LOG_ENCODING,
    PREFIX,
    alive_key,
    check_chunk,
    line_token_key,
    local_line_key,
    lockstep_key,
    log_key,
    mav_key,
    run_key,
)
from helisitl.transport.local_ends import LOCAL_LINE_LOOK_S, LocalEnds, LocalLineUnavailable
from helisitl.transport.local_line import LineClosed, LocalServer
from helisitl.transport.lockstep import LINE_ANNOUNCED_S, LINE_PEERS_MAX, LINE_QUERY_S, LockstepLine
from helisitl.transport.signing import SIGNING_KEY_ENV, FrameSigner, signing_key_from_env
from helisitl.transport.subscriptions import (
    BusFrame,
    FrameSubscription,
    Peer,
    PeerEvent,
    PeerWatch,
    Subscription,
    ValueSubscription,
    alive_peers,
)

__all__ = ["BATCH_MAX_FRAMES", "BATCH_MAX_SEQ", "BATCH_SPAN_US", "DEFAULT_CAPACITY", "DROP_WAIT_US", "ENCODING",
           "LINE_ANNOUNCED_S", "LINE_PEERS_MAX", "LINE_QUERY_S", "LOG_ENCODING", "PREFIX", "QUEUE_BATCHES",
           "SIGNING_KEY_ENV", "WAKE", "Bus", "BusConfig", "BusFrame", "BusLogHandler", "FrameBatcher", "FrameSigner",
           "FrameSubscription", "Peer", "PeerEvent", "PeerWatch", "Subscription", "ValueSubscription",
           "add_bus_arguments", "alive_key", "config_from_args", "free_tcp_port", "is_loopback", "line_token_key",
           "LineClosed", "LocalLineUnavailable", "local_line_key", "lockstep_key", "log_key", "loopback", "mav_key",
           "run_key", "signing_key_from_env"]  # fmt: skip

log = logging.getLogger(__name__)

_open_buses: "weakref.WeakSet[Bus]" = weakref.WeakSet()


def _matched(publisher, timeout: float) -> bool:
    """Wait up to ``timeout`` s until ``publisher`` has a matching subscriber somewhere."""
    deadline = time.monotonic() + timeout
    while not publisher.matching_status.matching:
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.002)
    return True


@atexit.register
def _close_forgotten_buses() -> None:
    # A Bus left open at exit would leave its inbox threads inside zenoh while the
    # interpreter shuts down; one waking up then aborts the process. Close them first.
    for bus in list(_open_buses):
        bus.close()


_LEVELS = {logging.DEBUG: 1, logging.INFO: 2, logging.WARNING: 3, logging.ERROR: 4, logging.CRITICAL: 5}


class Bus:
    """One process's connection to the bus of a run.

    >>> with Bus("run1", sysid=1, compid=1, name="autopilot") as bus:
    ...     bus.publish(heartbeat)
    ...     sub = bus.subscribe("ODOMETRY")
    ...     msg = sub.recv(timeout=1.0)
    """

    def __init__(
        self,
        run_id: str,
        sysid: int = 1,
        compid: int = 1,
        name: str = "proc",
        config: BusConfig | None = None,
        *,
        liveliness: bool = True,
    ):
        self.run_id = check_chunk("run id", run_id)
        self.name = check_chunk("process name", name)
        self.sysid, self.compid = sysid, compid
        self.config = config or BusConfig()
        self._encoder = FrameEncoder(sysid, compid, on_fitted=self._report_fitted)
        key = self.config.signing_key
        self._signer = FrameSigner(key) if key is not None else None
        self._sign_lock = threading.Lock()
        self._publishers: dict[str, object] = {}
        self._lock = threading.Lock()
        self._subscriptions: list[Inbox] = []
        self._decoded: list[Subscription] = []
        self._closed = False
        self._token = None
        # names published with zenoh's batching instead of express (frames nobody waits on)
        self.batched: set[str] = set()
        self._batchers: list[FrameBatcher] = []
        # names whose publishers wait for a stalled reader (zenoh BLOCK) rather than drop for it (module doc)
        self.blocking: set[str] = set()
        self.session = zenoh.open(self.config.zenoh_config())
        self._waker = Waker(self.session)
        self._line = LockstepLine(self.session, self.config, self.run_id, sysid, compid)
        self._local = LocalEnds(self.session, self.run_id, sysid, compid, self.config.line, self.config.signing_key)
        _open_buses.add(self)
        try:
            if liveliness:
                self.announce()
        except BaseException:
            self.session.close()
            raise

    def announce(self) -> None:
        """Declare this process's liveliness token (done at open unless ``liveliness=False``,
        for processes that must subscribe before the others may count on them)."""
        if self._token is None:
            key = alive_key(self.run_id, self.sysid, self.compid, self.name)
            self._token = self.session.liveliness().declare_token(key)

    def close(self):
        if self._closed:
            return
        for batcher in self._batchers:  # what is gathered still goes out
            batcher.flush()
        self._closed = True
        _open_buses.discard(self)
        for inbox in self._subscriptions:
            inbox.close()
        self._waker.close()
        self._line.close()
        self._local.close()
        self.session.close()
        for inbox in self._subscriptions:
            inbox.join()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- publishing -----------------------------------------------------------------

    def key(self, name: str, sysid: int | None = None, compid: int | None = None) -> str:
        return mav_key(
            self.run_id, self.sysid if sysid is None else sysid, self.compid if compid is None else compid, name
        )

    def _publisher(self, key: str, encoding: str, session=None):
        pub = self._publishers.get(key)
        if pub is None:
            with self._lock:
                pub = self._publishers.get(key)
                if pub is None:
                    pub = (session or self.session).declare_publisher(
                        key,
                        encoding=zenoh.Encoding(encoding),
                        congestion_control=self._congestion(key),
                        express=self.config.express and key.rsplit("/", 1)[-1] not in self.batched,
                    )
                    pub = hooks.wrap(pub, key, self.name)  # itself unless a hook is installed (test machinery)
                    self._publishers[key] = pub
        return pub

    def _congestion(self, key: str):
        name = key.rsplit("/", 1)[-1]
        return zenoh.CongestionControl.BLOCK if name in self.blocking else zenoh.CongestionControl.DROP

    def publish(self, msg) -> bytes:
        """Pack ``msg`` as this process (own sysid, compid and sequence) and publish it."""
        frame = self._encoder.pack(msg)
        pub = self._publisher(self.key(msg.get_type()), ENCODING)
        if self._signer is not None:
            return self._put_signed(pub.put, frame)
        pub.put(frame)
        return frame

    def _put_signed(self, put, frame: bytes, **kw) -> bytes:
        # signed and put under one lock: a receiver refuses a timestamp below the last one of our stream,
        # so two threads must not put in the other order than they signed
        with self._sign_lock:
            frame = self._signer.sign(frame)
            put(frame, **kw)
        return frame

    def publish_frame(
        self,
        name: str,
        frame: bytes,
        *,
        sysid: int | None = None,
        compid: int | None = None,
        attachment: bytes | None = None,
    ) -> None:
        """Publish an already packed frame, e.g. one relayed from another link (signed anew with the
        bus's key when signing is on)."""
        pub = self._publisher(self.key(name, sysid, compid), ENCODING)
        if self._signer is not None:
            self._put_signed(pub.put, frame, **({} if attachment is None else {"attachment": attachment}))
            return
        if attachment is None:
            pub.put(frame)
        else:
            pub.put(frame, attachment=attachment)

    def wait_for_subscriber(self, name: str, timeout: float = 10.0) -> bool:
        """Wait until some subscriber (in any process) would receive our ``name`` frames."""
        return _matched(self._publisher(self.key(name), ENCODING), timeout)

    def wait_for_lockstep_peer(self, name: str, timeout: float = 10.0) -> bool:
        """Wait until the peer's subscription to our lockstep line for ``name`` is matched: the line's
        own sessions have linked (some time after the main sessions did)."""
        if self._local.conn is not None:
            return not self._local.conn.closed  # connected is linked
        deadline = time.monotonic() + timeout
        self.open_line_to_peer(timeout)
        key = lockstep_key(self.run_id, self.sysid, self.compid, name)
        return _matched(self._publisher(key, ENCODING, self._lockstep_line()[0]), max(deadline - time.monotonic(), 0.0))

    def _report_fitted(self, name: str, fields: list[str]) -> None:
        text = (f"{name}: {', '.join(fields)} out of range for the wire: sent as +-inf (float) or clamped "
                f"(integer); reported once")  # fmt: skip
        log.warning("%s", text)
        try:
            self.log(text, logging.WARNING)
        except zenoh.ZError:
            pass

    @property
    def mav(self):
        """The MAVLink object this process packs with (for its ``*_encode`` helpers)."""
        return self._encoder.mav

    def log(
        self, message: str, level: int = logging.INFO, *, time_usec: int | None = None, file: str = "", line: int = 0
    ) -> None:
        """Publish one log line of this process (the recorder stores it as foxglove.Log)."""
        record = {"level": _LEVELS.get(level, 2), "message": message, "name": self.name, "file": file, "line": line}
        if time_usec is not None:
            record["time_usec"] = int(time_usec)
        self._publisher(log_key(self.run_id, self.name), LOG_ENCODING).put(json.dumps(record).encode())

    # -- subscribing ----------------------------------------------------------------

    def _key_for(self, pattern: str) -> str:
        # A bare message name (or '*') means that message from every source.
        relative = f"*/*/mav/{pattern}" if "/" not in pattern else pattern
        return f"{PREFIX}/{self.run_id}/{relative}"

    def _lockstep_line(self):
        """(session, waker) of the lockstep line: the main ones, or a low-latency session of its own
        (:mod:`helisitl.transport.lockstep`)."""
        if not self.config.lockstep_lowlatency:
            return self.session, self._waker
        return self._line.get()

    def open_line_to_peer(self, timeout: float = LINE_ANNOUNCED_S) -> bool:
        """Open the lockstep line once a peer's line is announced (:meth:`LockstepLine.open_to_peer`)."""
        if not self.config.lockstep_lowlatency or self._local.conn is not None:
            return True
        return self._line.open_to_peer(timeout)

    # -- the local line (helisitl.transport.local_ends) ------------------------------

    @property
    def local_server(self) -> LocalServer | None:
        return self._local.server

    @property
    def line_used(self) -> str:
        """The lockstep line's kind at this end: "zenoh" or "local" (the requester, connected)."""
        return self._local.used

    def serve_local_line(self) -> bool:
        """The answering end: listen for the requester on a local socket too (:meth:`LocalEnds.serve`),
        before the lockstep subscription, which then reads from both."""
        return self._local.serve()

    def connect_local_line(self, source: str, timeout: float = LOCAL_LINE_LOOK_S) -> bool:
        """The requesting end: connect to the local line of ``source`` (:meth:`LocalEnds.connect`)."""
        return self._local.connect(source, timeout)

    def _inbox(self, key: str, capacity: int, lossy: bool, remote_only: bool = False, line=None) -> Inbox:
        session, waker = line or (self.session, self._waker)
        handler = zenoh.handlers.RingChannel(capacity) if lossy else zenoh.handlers.FifoChannel(capacity)
        origin = zenoh.Locality.REMOTE if remote_only else zenoh.Locality.ANY
        waker = None if remote_only else waker  # wake-ups are local samples
        inbox = Inbox(session.declare_subscriber(key, handler, allowed_origin=origin), key, waker,
                       capacity=capacity, lossy=lossy)  # fmt: skip
        self._remember(inbox)
        return inbox

    def _remember(self, inbox: Inbox) -> None:
        # keep the inboxes whose threads close() must join; forget finished ones
        self._subscriptions = [i for i in self._subscriptions if not i.finished]
        self._subscriptions.append(inbox)

    def subscribe(
        self,
        pattern: str = "*",
        *,
        capacity: int = DEFAULT_CAPACITY,
        lossy: bool = False,
        remote_only: bool = False,
        names=None,
    ) -> Subscription:
        """Decoded messages. ``pattern``: a message name (``"ODOMETRY"``, ``"*"``) or a key
        expression relative to the run (``"1/*/mav/*"``: everything from system 1).

        A subscription also gets this process's own matching publications, unless
        ``remote_only``. ``names`` (with a pattern such as ``"*"``) keeps only those message names, in
        the order they arrived: one subscription over several names hands each sender's messages over in
        the order it sent them (zenoh keeps a session's order over its link), which one subscription per
        name cannot (a MISSION_ACK and the MISSION_COUNT after it would be read in either order).

        With ``names`` and a pattern ending in ``*``, zenoh is asked for those names only (one key each,
        merged in arrival order: :class:`~helisitl.transport.inbox.MergedInbox`): a ``"*"`` key would bring
        every sender's whole stream (the simulator's log batches) to this process to be dropped by name."""
        key = self._key_for(pattern)
        head, _, last = key.rpartition("/")
        if names is not None and last == "*":
            origin = zenoh.Locality.REMOTE if remote_only else zenoh.Locality.ANY
            declare = functools.partial(self.session.declare_subscriber, allowed_origin=origin)
            inbox = MergedInbox(declare, [f"{head}/{name}" for name in sorted(set(names))], capacity=capacity,
                                lossy=lossy)  # fmt: skip
            self._remember(inbox)
        else:
            inbox = self._inbox(key, capacity, lossy, remote_only)
        sub = Subscription(inbox, LinkCounters(), self.config.signing_key, None if names is None else frozenset(names))
        self._decoded.append(sub)
        return sub

    def subscribe_values(
        self,
        name: str,
        *,
        capacity: int = DEFAULT_CAPACITY,
        source: str = "*/*",
        lockstep: bool = False,
        serve_local: bool = False,
    ) -> ValueSubscription:
        """Message ``name`` from ``source`` ("<sysid>/<compid>", wildcards allowed) as tuples of its
        payload values in wire order (see :class:`~helisitl.protocol.frames.FastReader`); from the
        senders' private lockstep lines (:func:`lockstep_key`) if ``lockstep``: the local line's once
        :meth:`connect_local_line` connected, and with ``serve_local`` (the answering end) from a local line
        served now (:meth:`serve_local_line`) once a requester connects to it, else zenoh's."""
        if lockstep and serve_local:
            self.serve_local_line()
        if lockstep and (local := self._local.requester_values(name, source)) is not None:
            return local  # the requesting end on its local line
        if lockstep:
            key, line = lockstep_key(self.run_id, *source.split("/", 1), name), self._lockstep_line()
        else:
            key, line = self._key_for(f"{source}/mav/{name}"), None
        inbox = self._inbox(key, capacity, False, line=line)
        sub = ValueSubscription(inbox, name, LinkCounters(), self.config.signing_key)
        self._decoded.append(sub)
        return self._local.either_values(name, source, sub) if lockstep else sub

    def lockstep_publisher(self, name: str):
        """``put(frame)`` on this process's private lockstep line, local or zenoh (:meth:`LocalEnds.put`),
        through the publisher hooks. Signed when signing is on, each put anew: a re-sent frame gets a newer
        signature timestamp, so the peer's replay check takes it."""
        put = self._lockstep_put(name)
        if self._signer is None:
            return put
        return lambda frame: self._put_signed(put, frame)

    def _lockstep_put(self, name: str):
        key = lockstep_key(self.run_id, self.sysid, self.compid, name)
        return self._local.put(key, self.name, lambda: self._publisher(key, ENCODING, self._lockstep_line()[0]).put)

    def batcher(self, name: str, span_us: int = BATCH_SPAN_US) -> FrameBatcher:
        """A :class:`FrameBatcher` for frames of ``name`` on this process's ``mav/`` key (zenoh batching on)."""
        self.batched.add(name)
        batcher = FrameBatcher(self._publisher(self.key(name), ENCODING).put, span_us)
        self._batchers.append(batcher)
        return batcher

    def frame_publisher(self, name: str):
        """``put(frame)`` publishing packed frames of ``name`` under this process's key (the hot path;
        signed when signing is on)."""
        put = self._publisher(self.key(name), ENCODING).put
        if self._signer is None:
            return put
        return lambda frame: self._put_signed(put, frame)

    def packer(self, name: str, by_fields: bool = False):
        """``pack(values) -> frame`` for message ``name`` as this process: wire-order values (the FastPacker itself,
        :class:`~helisitl.protocol.frames.FastPacker`; an ArrayPacker wraps it), or with ``by_fields`` a mapping of
        field names; ValueError when the bus signs."""
        packer = self._encoder.packer(name)
        return packer.pack_fields if by_fields else packer

    def subscribe_frames(
        self,
        pattern: str = "*",
        *,
        capacity: int = DEFAULT_CAPACITY,
        lossy: bool = False,
        absolute: bool = False,
        remote_only: bool = False,
    ) -> FrameSubscription:
        """Raw frames with their keys and attachments (for relays and the recorder).
        ``absolute=True`` takes ``pattern`` as a full key expression."""
        key = pattern if absolute else self._key_for(pattern)
        return FrameSubscription(self._inbox(key, capacity, lossy, remote_only))

    # -- liveliness -----------------------------------------------------------------

    def peers(self, timeout: float = 1.0) -> list[Peer]:
        """Processes of this run alive now (this one included)."""
        return alive_peers(self.session.liveliness().get(alive_key(self.run_id, "*", "*", "*"), timeout=timeout))

    def watch_peers(self, sysid="*", compid="*", name="*") -> PeerWatch:
        """Alive/gone events; processes already alive come first as alive events."""
        sub = self.session.liveliness().declare_subscriber(
            alive_key(self.run_id, sysid, compid, name), zenoh.handlers.FifoChannel(256), history=True
        )
        inbox = Inbox(sub, capacity=256)
        self._remember(inbox)
        return PeerWatch(inbox)

    def wait_for_peer(self, name: str = "*", sysid="*", compid="*", timeout: float = 10.0) -> Peer | None:
        """The first matching process to be alive (now or within ``timeout`` s), else None."""
        with self.watch_peers(sysid, compid, name) as watch:
            return watch.first_alive(timeout)

    @property
    def counters(self) -> LinkCounters:
        """Receive counters summed over this bus's decoded subscriptions."""
        total = LinkCounters()
        for sub in self._decoded:
            total = total + sub.counters
        return total


class BusLogHandler(logging.Handler):
    """Forwards Python log records to the bus, so they land in the run's log file."""

    def __init__(self, bus: Bus, level=logging.INFO):
        super().__init__(level)
        self.bus = bus

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self.bus.log(self.format(record), record.levelno, file=record.pathname, line=record.lineno)
        except Exception:  # noqa: BLE001 - logging must never raise into the caller
            self.handleError(record)
