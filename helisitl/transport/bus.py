"""The zenoh bus between the processes of a run, carrying MAVLink 2 frames.

Key layout (``<run_id>`` is one chunk of ``[A-Za-z0-9_.-]``, so runs never see each other)::

    heli/<run_id>/<sysid>/<compid>/mav/<MSG_NAME>    one MAVLink 2 frame per sample,
                                                     encoding "application/mavlink"
    heli/<run_id>/log/<process_name>                 one JSON log record per sample
    heli/<run_id>/alive/<sysid>/<compid>/<name>      liveliness token of each process

The key names the frame's source (the sender's own ids, or the original source for a
frame relayed from UDP), so a subscriber picks messages by name and source without
decoding anything.

Topology. zenoh peers do not forward for other peers, so every pair of processes must
be linked directly. The default is one machine, loopback only, no multicast, no router:
every process listens on an OS-chosen loopback port (``tcp/127.0.0.1:0``); the launcher
picks one free port for a *hub* process to listen on (:func:`free_tcp_port`) and passes
``--connect tcp/127.0.0.1:PORT`` to the others. Each process then learns the others'
listening ports from the hub by gossip and connects to them directly. Parallel runs use
different ports and run ids and so never meet. Across machines, give real ``--listen``
and ``--connect`` endpoints, or run every process as a ``client`` of one zenoh router.

Flow control (issue 12: no silent loss, no stalled publisher). Publishers use zenoh's DROP
congestion control: a peer that stops reading (a SIGSTOPped recorder, ``heli-gcs watch | less``)
never blocks the publisher of the control loop; once that peer's link queue is full, its samples
are dropped for that peer only. Loss is never silent: the lockstep re-sends a state that was not
answered (``resends`` in heli-sim's summary), and the recorder counts frames missing from each
source by their MAVLink sequence numbers and writes the count into the log (the launcher then fails
the run). A caller that would rather be slowed down than lose a name adds it to
:attr:`Bus.blocking` (zenoh BLOCK, which after 5 s cuts a stalled peer off). Subscribers hold
at most ``capacity`` samples, also once a thread relays them for waits with a timeout
(:class:`_Inbox`): a FIFO subscription that is never read stops taking samples (its publishers
drop them for this process), a ``lossy=True`` one keeps only the newest.

The lockstep line has a zenoh session of its own in each of the two processes that use it
(:meth:`Bus.lockstep_publisher`, ``subscribe_values(..., lockstep=True)``), opened with zenoh's
low-latency transport: a put is written to the socket by the caller's thread, without the hand-off
to zenoh's transmit task of the normal transport (raw ping-pong on this 2-core machine: ~96 against
~141 us). Between two such sessions a link is low-latency; with any other (the hub, the recorder, a
ground station) zenoh negotiates the normal one, so DROP and the rest above still hold there. The
low-latency transport has no congestion control: a peer with a low-latency session that stops
reading the line blocks its sender, which here is the lockstep peer waiting on that very reader.
The two line sessions link explicitly: each announces its listen endpoint in a liveliness token
(:func:`line_token_key`) and connects to those already announced, which zenoh retries (a link found by
gossip that fails once, as happened under load, is never retried). ``BusConfig(lockstep_lowlatency=False)``
(``--no-lockstep-lowlatency``) keeps the line on the main session.

Signing (off by default). With a key (``BusConfig.signing_key``, one per run: ``heli-sitl run
--bus-signing`` draws it and hands it to its children in the environment, :data:`SIGNING_KEY_ENV`,
never on a command line), every frame a process publishes is MAVLink 2 signed (:class:`FrameSigner`)
and decoded subscriptions refuse frames that are unsigned, signed with another key or replayed
(``bad_signature``). Raw frame subscriptions (recorder, bridge) pass frames on unchecked; JSON log
records are not signed. Cost: bench/bus_signing.py.

Exposure. Listening beyond loopback without zenoh authentication (user/password or mutual TLS)
is refused unless explicitly asked for (``BusConfig.insecure``, ``--bus-insecure``).

zenoh must be closed explicitly or the process may hang at exit, so :class:`Bus` is a
context manager that always closes its session.
"""

import argparse
import atexit
import collections
import dataclasses
import hashlib
import json
import logging
import os
import queue
import re
import socket
import struct
import threading
import time
import weakref
from pathlib import Path

import zenoh

from helisitl.protocol import dialect
from helisitl.protocol.frames import (
    CRC_LEN,
    HEADER_V2,
    IFLAG_SIGNED,
    MAGIC_V2,
    SIGNATURE_LEN,
    FastReader,
    FrameDecoder,
    FrameEncoder,
    LinkCounters,
    frame_length,
    signing_timestamp_now,
    split_frames,
)
from helisitl.transport.faults import wrap_publisher

PREFIX = "heli"
ENCODING = "application/mavlink"
LOG_ENCODING = "text/json"
_CHUNK = re.compile(r"^[A-Za-z0-9_.\-]+$")
DEFAULT_CAPACITY = 4096
SIGNING_KEY_ENV = "HELI_BUS_SIGNING_KEY"  # the run's bus signing key (64 hex digits), for the launcher's children
QUEUE_BATCHES = 16  # zenoh's per-link queue of the data priority, in batches (its default 2, its maximum 16)
LINE_QUERY_S = 1.0  # how long a new lockstep line waits for the announcements of the others
LINE_ANNOUNCED_S = 10.0  # how long a line whose peer is known to be there waits for the peer's announcement
LINE_PEERS_MAX = 16  # announcements are anyone's: a bounded number of them is tried
DROP_WAIT_US = 50_000  # how long a DROP publisher waits for room before it drops (zenoh's default 1 ms)

log = logging.getLogger(__name__)


def _check_chunk(what: str, value: str) -> str:
    if not _CHUNK.match(value):
        raise ValueError(f"{what} {value!r} must be letters, digits, '_', '.' or '-'")
    return value


def mav_key(run_id: str, sysid, compid, name: str) -> str:
    return f"{PREFIX}/{run_id}/{sysid}/{compid}/mav/{name}"


def lockstep_key(run_id: str, sysid, compid, name: str) -> str:
    """The private line of the lockstep exchange: one frame per sample, express, read by the peer
    waiting for it (the simulator's ODOMETRY, the autopilot's HIL_ACTUATOR_CONTROLS). It lies
    outside the run's tree (:func:`run_key`) so that no recorder, bridge or ground station receives
    these samples: every receiver of a sample costs its sender and its peer a wake-up on this
    2-core class of machine (a third process receiving the ping-pong raised its round trip from
    ~190 to ~300 us). The same frames go on their ``mav/`` keys too, in batches (:class:`FrameBatcher`)."""
    return f"{PREFIX}-lockstep/{run_id}/{sysid}/{compid}/{name}"


def log_key(run_id: str, name: str) -> str:
    return f"{PREFIX}/{run_id}/log/{name}"


def alive_key(run_id: str, sysid, compid, name: str) -> str:
    return f"{PREFIX}/{run_id}/alive/{sysid}/{compid}/{name}"


def run_key(run_id: str) -> str:
    """Everything a run publishes (frames and logs; not liveliness)."""
    return f"{PREFIX}/{run_id}/**"


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A port that was free a moment ago, for the hub of a run to listen on."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def loopback(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


@dataclasses.dataclass(frozen=True)
class BusConfig:
    """How a process joins the bus. The default suits any process of a one-machine run."""

    mode: str = "peer"  # "peer", or "client" of a zenoh router given in ``connect``
    listen: tuple[str, ...] = ("tcp/127.0.0.1:0",)
    connect: tuple[str, ...] = ()
    multicast: bool = False
    lease_ms: int | None = None  # liveliness of a hung (not dead) peer expires after this
    # express: send each frame at once rather than batching; the lockstep loop waits on
    # every frame, so latency wins over throughput by default
    express: bool = True
    # authentication (zenoh usrpwd): our user and password, and the "user:password" lines we accept
    user: str | None = None
    password: str | None = None
    auth_dictionary: str | None = None
    # zenoh transport/link/tls settings, e.g. (("root_ca_certificate", "ca.pem"), ("enable_mtls", "true"))
    tls: tuple[tuple[str, str], ...] = ()
    insecure: bool = False  # listen beyond loopback without authentication, explicitly
    # the lockstep line on a second, low-latency zenoh session (module doc)
    lockstep_lowlatency: bool = True
    # MAVLink 2 signing of every frame on the bus (module doc); from SIGNING_KEY_ENV, never in to_args
    signing_key: bytes | None = dataclasses.field(default=None, repr=False)

    @classmethod
    def hub(cls, port: int) -> "BusConfig":
        return cls(listen=(loopback(port),))

    @classmethod
    def member(cls, hub_port: int) -> "BusConfig":
        return cls(connect=(loopback(hub_port),))

    def to_args(self) -> list[str]:
        """Command-line arguments reproducing this config (see :func:`add_bus_arguments`)."""
        args = ["--bus-mode", self.mode]
        for e in self.listen:
            args += ["--listen", e]
        if not self.listen:
            args += ["--no-listen"]
        for e in self.connect:
            args += ["--connect", e]
        if self.multicast:
            args.append("--multicast")
        if self.user is not None:
            args += ["--bus-user", self.user]
        if self.password is not None:
            args += ["--bus-password", self.password]
        if self.auth_dictionary is not None:
            args += ["--bus-auth-dictionary", self.auth_dictionary]
        for k, v in self.tls:
            args += ["--bus-tls", f"{k}={v}"]
        if self.insecure:
            args.append("--bus-insecure")
        if not self.lockstep_lowlatency:
            args.append("--no-lockstep-lowlatency")
        return args

    @property
    def authenticated(self) -> bool:
        """Every peer that links to us must prove who it is: user/password, or TLS with client certificates."""
        usrpwd = self.user is not None and self.password is not None and self.auth_dictionary is not None
        tls = dict(self.tls)
        mtls = str(tls.get("enable_mtls", "false")).lower() == "true" and "root_ca_certificate" in tls
        return usrpwd or (mtls and all(_protocol(e) in ("tls", "quic") for e in self.listen if not is_loopback(e)))

    def check_exposure(self) -> None:
        """Refuse to listen beyond loopback without authentication unless ``insecure`` (ValueError)."""
        if self.mode != "peer" or self.insecure or self.authenticated:
            return
        exposed = [e for e in self.listen if not is_loopback(e)]
        if exposed:
            raise ValueError(
                f"listening on {', '.join(exposed)} beyond loopback without authentication: anyone who reaches "
                "the port joins the run and can command the vehicle. Give --bus-user/--bus-password/"
                "--bus-auth-dictionary or TLS with client certificates (--bus-tls enable_mtls=true ...), or "
                "--bus-insecure to accept that"
            )

    def zenoh_config(self, *, lowlatency: bool = False, line_listen=None, line_peers=()) -> zenoh.Config:
        """The session's config; ``lowlatency``: that of the lockstep line's session (module doc), which
        listens on ``line_listen`` (default: the main one's hosts, ports the OS picks) and connects to the
        lines of ``line_peers`` too."""
        if self.mode not in ("peer", "client"):
            raise ValueError(f"bus mode must be 'peer' or 'client', not {self.mode!r}")
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps(self.mode))
        connect = list(self.connect)
        listen = list(self.listen) if self.mode == "peer" else []
        if lowlatency:
            # linked to the process's own main session too when that listens on a known port (a hub): the
            # others learn of this session through it, by gossip; and to the lines already announced,
            # explicitly, which zenoh retries until they link (a gossiped link that fails once is not retried)
            connect += [e for e in listen if _any_port(e) != e and e not in connect]
            connect += [e for e in line_peers if e not in connect]
            listen = [_any_port(e) for e in listen] if line_listen is None else list(line_listen)
            conf.insert_json5("transport/unicast/lowlatency", "true")
            conf.insert_json5("transport/unicast/qos/enabled", "false")  # zenoh: required by lowlatency
        conf.insert_json5("connect/endpoints", json.dumps(connect))
        conf.insert_json5("listen/endpoints", json.dumps(listen))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast))
        if self.lease_ms is not None:
            conf.insert_json5("transport/link/tx/lease", json.dumps(self.lease_ms))
        # DROP (module doc): room for 16 batches rather than 2, and up to DROP_WAIT_US for room before a
        # frame is dropped: a healthy reader whose link thread is descheduled on a loaded machine loses
        # nothing (2 batches and zenoh's 1 ms lost ~0.1 % of a 5 s run's frames); once a frame has been
        # dropped for a stalled reader, zenoh drops the next ones at once until its queue moves again
        conf.insert_json5("transport/link/tx/queue/size/data", json.dumps(QUEUE_BATCHES))
        conf.insert_json5("transport/link/tx/queue/congestion_control/drop/wait_before_drop", json.dumps(DROP_WAIT_US))
        self.check_exposure()
        if self.user is not None and self.password is not None:
            conf.insert_json5("transport/auth/usrpwd/user", json.dumps(self.user))
            conf.insert_json5("transport/auth/usrpwd/password", json.dumps(self.password))
        if self.auth_dictionary is not None:
            conf.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(self.auth_dictionary))
        for k, v in self.tls:
            value = v.lower() == "true" if v.lower() in ("true", "false") else v
            conf.insert_json5(f"transport/link/tls/{k}", json.dumps(value))
        return conf


_LOOPBACK_HOSTS = ("localhost", "::1", "[::1]")


def _any_port(endpoint: str) -> str:
    """``tcp/127.0.0.1:7447`` -> ``tcp/127.0.0.1:0`` (a listen endpoint on the same host); others as they are."""
    head, sep, port = endpoint.rpartition(":")
    return f"{head}:0" if sep and port.isdigit() and "/" in head and port != "0" else endpoint


def _line_listen(endpoints, choose: bool = True) -> list[str]:
    """Listen endpoints of a lockstep line's session with their ports chosen now, so that they can be
    announced (:func:`line_token_key`): ``tcp/HOST:0`` and ``tcp/HOST:PORT`` -> ``tcp/HOST:<free port>``
    (``choose=False``: ``tcp/HOST:0``). Only TCP: another transport's address (a unix socket's path) is
    the main session's own; the line then links by connecting out."""
    out = []
    for e in endpoints:
        head, sep, port = e.rpartition(":")
        if _protocol(e) != "tcp" or not sep or not port.isdigit():
            continue
        host = head.partition("/")[2].strip("[]")
        try:
            out.append(f"{head}:{free_tcp_port(host)}" if choose else f"{head}:0")
        except OSError:
            out.append(f"{head}:0")
    return out


def line_token_key(run_id: str, sysid, compid, endpoint: str = "*") -> str:
    """Liveliness key announcing where a process's lockstep line listens (``/`` of the endpoint as ``~``)."""
    return f"{PREFIX}-lockstep/{run_id}/endpoint/{sysid}/{compid}/{endpoint.replace('/', '~')}"


def _protocol(endpoint: str) -> str:
    return endpoint.partition("/")[0]


def _parses(endpoint: str) -> bool:
    """Whether zenoh takes ``endpoint`` as a connect endpoint: an announced one is anyone's text, and one
    zenoh refuses (``tcp/``) would make opening the line's session fail."""
    try:
        zenoh.Config().insert_json5("connect/endpoints", json.dumps([endpoint]))
    except (zenoh.ZError, ValueError):
        return False
    return True


def is_loopback(endpoint: str) -> bool:
    """Whether a zenoh endpoint (``tcp/127.0.0.1:7447``, ``tcp/[::1]:0``) is on loopback only."""
    address = endpoint.partition("/")[2].split("#", 1)[0].split("?", 1)[0]
    host = address.rpartition(":")[0] if address.count(":") == 1 or address.startswith("[") else address
    host = host.strip()
    return host in _LOOPBACK_HOSTS or host.startswith("127.")


def add_bus_arguments(parser: argparse.ArgumentParser, *, run_id_required: bool = False) -> None:
    """The bus options every heli-sitl process takes (``--run-id``, ``--connect``, ...)."""
    g = parser.add_argument_group("bus")
    g.add_argument(
        "--run-id",
        required=run_id_required,
        default=None if run_id_required else "default",
        help="run id; runs with different ids never meet",
    )
    g.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    g.add_argument(
        "--listen",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help="zenoh endpoint to listen on (default tcp/127.0.0.1:0, an ephemeral loopback port)",
    )
    g.add_argument("--no-listen", action="store_true", help="do not listen at all")
    g.add_argument("--bus-mode", choices=("peer", "client"), default="peer")
    g.add_argument("--multicast", action="store_true", help="enable zenoh multicast scouting (off by default)")
    g.add_argument("--bus-user", help="zenoh user/password authentication: our user name")
    g.add_argument("--bus-password", help="... and password (or --bus-password-file)")
    g.add_argument("--bus-password-file", metavar="PATH", help="read the password from this file")
    g.add_argument("--bus-auth-dictionary", metavar="PATH", help="the user:password lines of peers we accept")
    g.add_argument("--bus-tls", action="append", default=[], metavar="KEY=VALUE",
                   help="a zenoh transport/link/tls setting (repeatable), e.g. enable_mtls=true")  # fmt: skip
    g.add_argument("--bus-insecure", action="store_true",
                   help="listen beyond loopback without authentication (anyone reaching it joins the run)")  # fmt: skip
    g.add_argument("--no-lockstep-lowlatency", dest="lockstep_lowlatency", action="store_false",
                   help="the lockstep line on the main zenoh session, not on a low-latency one of its own")  # fmt: skip


def config_from_args(ns: argparse.Namespace) -> BusConfig:
    listen = () if ns.no_listen else tuple(ns.listen or ("tcp/127.0.0.1:0",))
    password = getattr(ns, "bus_password", None)
    if getattr(ns, "bus_password_file", None):
        password = Path(ns.bus_password_file).read_text().strip()
    tls = tuple(tuple(item.split("=", 1)) for item in getattr(ns, "bus_tls", ()) if "=" in item)
    config = BusConfig(mode=ns.bus_mode, listen=listen, connect=tuple(ns.connect), multicast=ns.multicast,
                       user=getattr(ns, "bus_user", None), password=password,
                       auth_dictionary=getattr(ns, "bus_auth_dictionary", None), tls=tls,
                       insecure=getattr(ns, "bus_insecure", False),
                       lockstep_lowlatency=getattr(ns, "lockstep_lowlatency", True),
                       signing_key=signing_key_from_env())  # fmt: skip
    config.check_exposure()
    return config


def signing_key_from_env() -> bytes | None:
    """The run's bus signing key from :data:`SIGNING_KEY_ENV` (None when unset; ValueError when malformed)."""
    text = os.environ.get(SIGNING_KEY_ENV)
    if not text:
        return None
    key = bytes.fromhex(text.strip())
    if len(key) != 32:
        raise ValueError(f"{SIGNING_KEY_ENV} must be 64 hex digits (a 32-byte key)")
    return key


class FrameSigner:
    """Signs packed MAVLink 2 frames with a key (MAVLink 2 signing: the signed flag, the CRC anew,
    link id, a 48-bit timestamp that only grows, and the first 6 bytes of SHA-256(key + frame)).
    A frame already signed (relayed from a signed UDP link) is signed anew; MAVLink 1 is left as is.
    Thread-safe. ``link_id`` tells apart two processes that speak with the same ids."""

    def __init__(self, key: bytes, link_id: int | None = None):
        if len(key) != 32:
            raise ValueError("a MAVLink signing key is 32 bytes")
        mod = dialect.load()
        self._key = key
        self._link = bytes((os.getpid() & 0xFF if link_id is None else link_id,))
        self._extra = {msgid: bytes((cls.crc_extra,)) for msgid, cls in mod.mavlink_map.items()}
        self._crc = mod.mcrf4xx
        self._x25 = mod.x25crc
        self._stamp = 0
        self._lock = threading.Lock()

    def _crc16(self, data: bytes, extra: bytes) -> int:
        if self._crc is not None:
            return self._crc(extra, self._crc(data, 0xFFFF))
        x = self._x25(data)
        x.accumulate(extra)
        return x.crc

    def sign(self, frame: bytes) -> bytes:
        if len(frame) < HEADER_V2 + CRC_LEN or frame[0] != MAGIC_V2:
            return frame
        end = len(frame) - CRC_LEN - (SIGNATURE_LEN if frame[2] & IFLAG_SIGNED else 0)
        extra = self._extra.get(frame[7] | (frame[8] << 8) | (frame[9] << 16))
        if extra is None:
            return frame
        head = bytes((MAGIC_V2, frame[1], IFLAG_SIGNED)) + frame[3:end]
        crc = self._crc16(head[1:], extra)
        with self._lock:
            self._stamp = stamp = max(self._stamp + 1, signing_timestamp_now())
        body = head + struct.pack("<HB", crc, self._link[0]) + stamp.to_bytes(6, "little")
        return body + hashlib.sha256(self._key + body).digest()[:6]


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


WAKE = b"heli-bus-wake"  # attachment of the local sample that ends a blocking wait at its deadline


def _is_wake(sample) -> bool:
    attachment = sample.attachment
    return attachment is not None and attachment.to_bytes() == WAKE


def _wake_key(key_expr: str) -> str:
    """A concrete key that the subscription's key expression matches."""
    return "/".join("_wake" if chunk in ("*", "**") or "*" in chunk else chunk for chunk in key_expr.split("/"))


class _Waker:
    """Ends blocking receives at their deadline: one thread per bus, asleep until the earliest
    deadline, that then puts a wake-up sample (session-local, never on the network) on the key of
    the waiting subscription. The hot receive thus blocks inside zenoh itself (one hand-off per
    sample, no relay thread), and still has a timeout. A wait sets its deadline with two attribute
    writes; the thread is only signalled when a deadline comes earlier than the one it sleeps for."""

    def __init__(self, session):
        self._session = session
        self._inboxes: list[_Inbox] = []
        self._event = threading.Event()
        self._lock = threading.Lock()
        self.next_deadline = float("inf")
        self._closed = False
        self._thread: threading.Thread | None = None

    def add(self, inbox: "_Inbox") -> None:
        with self._lock:
            self._inboxes.append(inbox)
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="bus-waker", daemon=True)
                self._thread.start()

    def poke(self) -> None:
        self._event.set()

    def _run(self) -> None:
        while not self._closed:
            now = time.monotonic()
            nearest = float("inf")
            with self._lock:
                inboxes = list(self._inboxes)
            for inbox in inboxes:
                if not inbox.waiting:
                    continue
                deadline = inbox.deadline
                if deadline <= now:
                    if inbox.woken != inbox.wait_id:
                        inbox.woken = inbox.wait_id
                        try:
                            self._session.put(
                                inbox.wake_key, b"", attachment=WAKE, allowed_destination=zenoh.Locality.SESSION_LOCAL
                            )
                        except zenoh.ZError:  # session closing
                            return
                else:
                    nearest = min(nearest, deadline)
            self.next_deadline = nearest
            self._event.wait(min(nearest - now, 1.0) if nearest != float("inf") else 1.0)
            self._event.clear()

    def close(self) -> None:
        self._closed = True
        self._event.set()
        if self._thread is not None:
            self._thread.join(2.0)


class _Inbox:
    """A zenoh FIFO subscriber with a wait that has a timeout and that Ctrl-C can interrupt.

    zenoh's own blocking ``recv()`` has no timeout and holds off signals, so the first
    time someone waits, a daemon thread starts moving samples (in order) from the FIFO
    into a Python queue. Until then ``try_get`` reads the FIFO directly, which is the
    cheapest path for consumers that poll in bulk. That queue holds ``capacity`` samples like
    the channel (issue 12: it used to be unbounded): when it is full the relay waits (FIFO: the
    subscription stops taking samples, as an unread channel does) or, for a lossy
    subscription, drops the oldest (``overflowed`` counts them). At most twice ``capacity``
    samples are thus held, the channel's and the queue's.

    A subscriber cannot be undeclared while that thread is blocked in it, so closing
    only marks it; the thread undeclares it on the next sample, or the session's close
    ends it (and :meth:`join` then waits for the thread, which must not be left inside
    zenoh when the interpreter shuts down).
    """

    def __init__(
        self,
        subscriber,
        key_expr: str | None = None,
        waker: _Waker | None = None,
        *,
        capacity: int = DEFAULT_CAPACITY,
        lossy: bool = False,
    ):
        self._sub = subscriber
        self._capacity, self._lossy = max(1, capacity), lossy
        self.overflowed = 0  # lossy: samples the relay dropped, oldest first
        self._queue: queue.Queue | None = None
        self._pump_thread: threading.Thread | None = None
        self._closed = False
        # blocking waits (:meth:`wait`)
        self._waker = waker
        self.wake_key = None if key_expr is None else _wake_key(key_expr)
        self.waiting = False
        self.deadline = 0.0
        self.wait_id = 0
        self.woken = 0
        self._registered = False

    def try_get(self):
        if self._closed:
            return None
        if self._queue is not None:
            try:
                return self._queue.get_nowait()
            except queue.Empty:
                return None
        try:
            while (sample := self._sub.try_recv()) is not None and _is_wake(sample):
                pass  # a wake-up that came after its wait had ended
            return sample
        except zenoh.ZError:
            return None

    def wait(self, timeout: float):
        """The next sample, blocking in zenoh's own receive in this thread; None after ``timeout``
        seconds. Cheaper than :meth:`get` (no relay thread); needs a bus waker, and is not
        interruptible by Ctrl-C before the timeout. Do not mix with :meth:`get` on one inbox."""
        sample = self.try_get()
        if sample is not None or self._closed or timeout <= 0:
            return sample
        if self._waker is None or self._queue is not None:
            return self.get(timeout)
        if not self._registered:
            self._registered = True
            self._waker.add(self)
        deadline = time.monotonic() + timeout
        self.wait_id += 1
        self.deadline = deadline
        self.waiting = True
        if deadline < self._waker.next_deadline:
            self._waker.poke()
        try:
            while True:
                try:
                    sample = self._sub.recv()
                except zenoh.ZError:
                    return None
                if not _is_wake(sample):
                    return sample
                if time.monotonic() >= deadline:
                    return None
        finally:
            self.waiting = False

    def get(self, timeout: float | None):
        sample = self.try_get()
        if sample is not None or timeout == 0 or self._closed:
            return sample
        if self._queue is None:
            self._queue = queue.Queue(self._capacity)
            self._pump_thread = threading.Thread(target=self._pump, name="bus-inbox", daemon=True)
            self._pump_thread.start()
        try:
            return self._queue.get(timeout=timeout)
        except queue.Empty:
            return None

    def _pump(self):
        while not self._closed:
            try:
                sample = self._sub.recv()
            except zenoh.ZError:  # subscriber or session closed
                return
            if not _is_wake(sample):
                self._hand_over(sample)
        self._undeclare()

    def _hand_over(self, sample) -> None:
        q = self._queue
        if self._lossy:
            while True:
                try:
                    q.put_nowait(sample)
                    return
                except queue.Full:
                    try:
                        q.get_nowait()
                        self.overflowed += 1
                    except queue.Empty:
                        pass
        while not self._closed:  # FIFO: wait for the reader, as the channel does
            try:
                q.put(sample, timeout=0.2)
                return
            except queue.Full:
                continue

    def _undeclare(self):
        try:
            self._sub.undeclare()
        except (zenoh.ZError, RuntimeError):
            pass

    def close(self):
        if self._closed:
            return
        self._closed = True
        if self._pump_thread is None:
            self._undeclare()

    @property
    def finished(self) -> bool:
        return self._closed and (self._pump_thread is None or not self._pump_thread.is_alive())

    def join(self, timeout: float = 2.0):
        if self._pump_thread is not None:
            self._pump_thread.join(timeout)


class _OverInbox:
    """``close()`` and ``with`` of the subscriptions: each reads one :class:`_Inbox`."""

    _inbox: _Inbox

    def close(self):
        self._inbox.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class FrameSubscription(_OverInbox):
    """Raw frames of the keys matching a pattern, in arrival order, undecoded."""

    def __init__(self, inbox: _Inbox):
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
    frames (a :class:`FrameBatcher`'s) gives each of its messages in turn.
    """

    def __init__(
        self, inbox: _Inbox, counters: LinkCounters, signing_key: bytes | None = None, names: frozenset | None = None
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


class _SignedReader:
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

    def __init__(self, inbox: _Inbox, name: str, counters: LinkCounters, signing_key: bytes | None = None):
        self._inbox = inbox
        self.counters = counters
        self._reader = FastReader(name, counters) if signing_key is None else _SignedReader(name, counters, signing_key)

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


class PeerWatch(_OverInbox):
    """Liveliness events of a run's processes: alive when a token appears, not when it goes."""

    def __init__(self, inbox: _Inbox):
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
        # a gap (issue 12: the replies to a hostile burst made a batch span ~150, "lost 109694 frames")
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
        self.run_id = _check_chunk("run id", run_id)
        self.name = _check_chunk("process name", name)
        self.sysid, self.compid = sysid, compid
        self.config = config or BusConfig()
        self._encoder = FrameEncoder(sysid, compid, on_fitted=self._report_fitted)
        key = self.config.signing_key
        self._signer = FrameSigner(key) if key is not None else None
        self._sign_lock = threading.Lock()
        self._publishers: dict[str, object] = {}
        self._lock = threading.Lock()
        self._subscriptions: list[_Inbox] = []
        self._decoded: list[Subscription] = []
        self._closed = False
        self._token = None
        # names published with zenoh's batching instead of express (frames nobody waits on)
        self.batched: set[str] = set()
        self._batchers: list[FrameBatcher] = []
        # names whose publishers wait for a stalled reader (zenoh BLOCK) rather than drop for it (module doc)
        self.blocking: set[str] = set()
        self.session = zenoh.open(self.config.zenoh_config())
        self._waker = _Waker(self.session)
        self._lockstep_session = self._lockstep_waker = None  # opened by the first lockstep use
        self._line_tokens: list = []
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

    # -- lifetime -------------------------------------------------------------------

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
        if self._lockstep_session is not None:
            self._lockstep_waker.close()
            self._lockstep_session.close()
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
                    pub = wrap_publisher(pub, key, self.name)  # itself unless HELI_BUS_FAULTS says otherwise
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
        """(session, waker) of the lockstep line: the main ones, or a low-latency session (module doc)."""
        if not self.config.lockstep_lowlatency:
            return self.session, self._waker
        with self._lock:
            if self._lockstep_session is None:
                self._open_line()
        return self._lockstep_session, self._lockstep_waker

    def _line_peers(self) -> list[str]:
        """The listen endpoints other processes of this run announced for their lockstep lines."""
        found = []
        try:
            for reply in self.session.liveliness().get(line_token_key(self.run_id, "*", "*"), timeout=LINE_QUERY_S):
                if reply.ok is not None:
                    found.append(str(reply.ok.key_expr).rsplit("/", 1)[-1].replace("~", "/"))
        except zenoh.ZError:
            pass
        usable = [e for e in found if _protocol(e) in ("tcp", "tls", "quic", "unixsock-stream") and _parses(e)]
        return usable[:LINE_PEERS_MAX]

    def open_line_to_peer(self, timeout: float = LINE_ANNOUNCED_S) -> bool:
        """Open the lockstep line once a peer's line is announced (a peer known to be there: heli-sim after
        the autopilot's HEARTBEAT), so that it connects explicitly: a line opened before the announcement
        has come finds none, and a link left to zenoh's gossip does not always form (it did not, 1 run in 6
        of a test). False when none came within ``timeout`` (the line then opens on gossip alone)."""
        if not self.config.lockstep_lowlatency or self.config.mode != "peer":
            return True
        with self._lock:
            if self._lockstep_session is not None:
                return True
        deadline = time.monotonic() + timeout
        while not (peers := self._line_peers()) and time.monotonic() < deadline:
            time.sleep(0.05)
        with self._lock:
            if self._lockstep_session is None:
                self._open_line(peers)
        return bool(peers)

    def _open_line(self, peers: list[str] | None = None) -> None:
        """Open the line's session linked to the lines announced (``peers``, else those found now), then
        announce ours (module doc)."""
        if peers is None:
            peers = self._line_peers() if self.config.mode == "peer" else []
        peer = self.config.mode == "peer"
        chosen = _line_listen(self.config.listen) if peer else []
        any_port = _line_listen(self.config.listen, choose=False) if peer else []
        # then: a chosen port taken meanwhile (the OS chooses; gossip links it), and last an announced peer
        # that zenoh refuses after all (they are anyone's): gossip alone
        attempts = [(chosen, peers), (any_port, peers), (any_port, [])]
        for k, (listen, connect) in enumerate(attempts):
            try:
                session = zenoh.open(self.config.zenoh_config(lowlatency=True, line_listen=listen, line_peers=connect))
                break
            except zenoh.ZError:
                if k == len(attempts) - 1:
                    raise
        self._lockstep_session, self._lockstep_waker = session, _Waker(session)
        for e in listen:
            if not e.endswith(":0"):
                key = line_token_key(self.run_id, self.sysid, self.compid, e)
                self._line_tokens.append(self.session.liveliness().declare_token(key))

    def _inbox(self, key: str, capacity: int, lossy: bool, remote_only: bool = False, line=None) -> _Inbox:
        session, waker = line or (self.session, self._waker)
        handler = zenoh.handlers.RingChannel(capacity) if lossy else zenoh.handlers.FifoChannel(capacity)
        origin = zenoh.Locality.REMOTE if remote_only else zenoh.Locality.ANY
        waker = None if remote_only else waker  # wake-ups are local samples
        inbox = _Inbox(session.declare_subscriber(key, handler, allowed_origin=origin), key, waker,
                       capacity=capacity, lossy=lossy)  # fmt: skip
        self._remember(inbox)
        return inbox

    def _remember(self, inbox: _Inbox) -> None:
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
        name cannot (a MISSION_ACK and the MISSION_COUNT after it would be read in either order)."""
        inbox = self._inbox(self._key_for(pattern), capacity, lossy, remote_only)
        sub = Subscription(inbox, LinkCounters(), self.config.signing_key, None if names is None else frozenset(names))
        self._decoded.append(sub)
        return sub

    def subscribe_values(
        self, name: str, *, capacity: int = DEFAULT_CAPACITY, source: str = "*/*", lockstep: bool = False
    ) -> ValueSubscription:
        """Message ``name`` from ``source`` ("<sysid>/<compid>", wildcards allowed) as tuples of its
        payload values in wire order (see :class:`~helisitl.protocol.frames.FastReader`); from the
        senders' private lockstep lines (:func:`lockstep_key`) if ``lockstep``."""
        if lockstep:
            key, line = lockstep_key(self.run_id, *source.split("/", 1), name), self._lockstep_line()
        else:
            key, line = self._key_for(f"{source}/mav/{name}"), None
        inbox = self._inbox(key, capacity, False, line=line)
        sub = ValueSubscription(inbox, name, LinkCounters(), self.config.signing_key)
        self._decoded.append(sub)
        return sub

    def lockstep_publisher(self, name: str):
        """``put(frame)`` of one frame on this process's express private line (:func:`lockstep_key`)."""
        key = lockstep_key(self.run_id, self.sysid, self.compid, name)
        return self._publisher(key, ENCODING, self._lockstep_line()[0]).put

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

    def packer(self, name: str):
        """``pack(values) -> frame`` for message ``name`` as this process (wire-order values; see
        :class:`~helisitl.protocol.frames.FastPacker`); publish the frame with :meth:`publish_frame`."""
        return self._encoder.packer(name).pack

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
        replies = self.session.liveliness().get(alive_key(self.run_id, "*", "*", "*"), timeout=timeout)
        found = []
        for reply in replies:
            peer = Peer.from_key(str(reply.ok.key_expr)) if reply.ok is not None else None
            if peer is not None:
                found.append(peer)
        return sorted(set(found), key=lambda p: (p.sysid, p.compid, p.name))

    def watch_peers(self, sysid="*", compid="*", name="*") -> PeerWatch:
        """Alive/gone events; processes already alive come first as alive events."""
        sub = self.session.liveliness().declare_subscriber(
            alive_key(self.run_id, sysid, compid, name), zenoh.handlers.FifoChannel(256), history=True
        )
        inbox = _Inbox(sub, capacity=256)
        self._remember(inbox)
        return PeerWatch(inbox)

    def wait_for_peer(self, name: str = "*", sysid="*", compid="*", timeout: float = 10.0) -> Peer | None:
        """The first matching process to be alive (now or within ``timeout`` s), else None."""
        deadline = time.monotonic() + timeout
        with self.watch_peers(sysid, compid, name) as watch:
            while (remaining := deadline - time.monotonic()) > 0:
                event = watch.recv(remaining)
                if event is None:
                    return None
                if event.alive:
                    return event.peer
        return None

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
