"""A MAVLink UDP endpoint on the bus, for ground stations (MAVProxy, QGroundControl, scripts).

The endpoint is a mavutil-style connection string: ``udpin:127.0.0.1:14550`` (or ``udp:``) listens
and serves every tool that sends to it, each at its own address; ``udpout:127.0.0.1:14550`` sends
to one tool listening there (QGroundControl listens on 14550). Only UDP: datagrams keep frame
boundaries, which is what lets the receive path drop a bad frame without losing the next.

Clients (``udpin``): an address becomes a client with its first good frame and stays one while it
sends; one silent for ``client_timeout`` wall seconds is forgotten (MAVProxy and QGC send a HEARTBEAT
every second). The client table is owned by a lock: the receive thread adds and refreshes, the send
thread takes a snapshot, so neither iterates what the other mutates.

Routing: frames addressed to a system/component (a ``target_system`` field, not 0) go to the client
from which that system/component was heard (each tool gets its own mission and command answers);
to every client when nobody is known by that address; frames without a target go to every client.

What goes out: by default the telemetry and services a ground station uses (:data:`GCS_MESSAGES`:
heartbeat, status, attitude, positions, home, version, mission and command traffic, message intervals,
parameters, statustext, time sync and ping, the heli services, the simulator's clock and pacing),
HELI_CTRL_POS at most ``CONTROLLER_HZ`` per wall second (heli-gcs status shows errors and margins
from it), nothing of the 1 kHz lockstep internals; ``everything=True`` (``heli-sitl run --udp-all``)
forwards every frame of the run, or give a ``pattern``.

Both directions, in two threads of a process that has a :class:`~helisitl.transport.bus.Bus`:

- UDP -> bus: each datagram goes through the shared receive path
  (:class:`~helisitl.protocol.frames.FrameDecoder`); good frames are published under
  their own source ids (``heli/<run>/<sysid>/<compid>/mav/<NAME>``), tagged so this
  bridge does not echo them back.
- bus -> UDP: frames of the run are sent unchanged, or re-signed when signing is on, each sender's
  in the order it sent them (one subscription over the run's keys, filtered by name).

Signing (MAVLink 2): with a key, frames from UDP that are unsigned, signed with another
key, or replayed are dropped and counted as ``bad_signature``; frames to UDP are signed
with the key, keeping their source ids and sequence numbers. A sender none of whose frames
passed never becomes a client, so a refused sender receives nothing.

A fleet: one bridge serves every vehicle of the run (system ids 1..N on one bus) on its one port, as
MAVProxy's ``vehicle N`` expects: each vehicle's HEARTBEATs reach every client, and frames addressed to a
system go to the client that system was heard from. ``serve_sysids`` narrows a bridge to some vehicles'
frames (a single-vehicle client such as MAVSDK); :func:`start_vehicle_bridges` opens one such port per
vehicle, PX4's convention (14540 + i for the i-th vehicle).

Spoofing: a frame from UDP that claims a vehicle's own system id (its autopilot, its simulator, any
component of it) is dropped and counted in ``spoofed``: only a vehicle's own processes speak as that
vehicle on the bus. The vehicles are the ``vehicle_sysids`` given and every system whose autopilot
(component 1) has beaten on the bus, whichever port they are served on; a HEARTBEAT that a bridge relayed
from UDP makes no vehicle (a client claiming component 1 would otherwise have its own frames dropped).

The first HEARTBEAT a client gets from the vehicle is its autopilot's (component 1): ground stations
pick their target from an autopilot HEARTBEAT, and MAVProxy sends what is typed before that to
system 0 (a ``wp load`` is lost). So a new client is greeted at once with the latest autopilot
HEARTBEAT of each vehicle (one that came within ``client_timeout``), and a HEARTBEAT of any other
component of a vehicle (the simulator's, component 220) goes to a client only once that client has
had the vehicle's autopilot HEARTBEAT; other systems' HEARTBEATs (ground stations) pass as before.
"""

import hashlib
import re
import select
import socket
import struct
import threading
import time
import uuid
from collections.abc import Iterable

from helisitl.protocol import dialect
from helisitl.protocol.constants import AUTOPILOT_COMPID, GCS_SYSID
from helisitl.protocol.frames import (
    HEADER_V1,
    HEADER_V2,
    MAGIC_V2,
    FrameDecoder,
    FrameEncoder,
    LinkCounters,
    message_id,
    split_frames,
)
from helisitl.transport.bus import Bus

GCS_MESSAGES = frozenset((
    "HEARTBEAT", "SYS_STATUS", "EXTENDED_SYS_STATE", "ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT",
    "VFR_HUD", "HOME_POSITION", "GPS_GLOBAL_ORIGIN", "AUTOPILOT_VERSION", "PROTOCOL_VERSION", "MESSAGE_INTERVAL",
    "STATUSTEXT", "SYSTEM_TIME",
    "COMMAND_LONG", "COMMAND_INT", "COMMAND_ACK", "SET_MODE", "PARAM_VALUE", "PARAM_REQUEST_LIST",
    "PARAM_REQUEST_READ", "PARAM_SET", "MISSION_COUNT", "MISSION_ITEM", "MISSION_ITEM_INT", "MISSION_REQUEST",
    "MISSION_REQUEST_INT", "MISSION_REQUEST_LIST", "MISSION_ACK", "MISSION_CLEAR_ALL", "MISSION_CURRENT",
    "MISSION_SET_CURRENT", "MISSION_ITEM_REACHED", "TIMESYNC", "PING", "NAMED_VALUE_FLOAT", "NAMED_VALUE_INT",
    "HELI_BOUNDARY", "HELI_BOUNDARY_ACK", "HELI_BOUNDARY_REQUEST", "HELI_TRAJECTORY", "HELI_TRAJECTORY_ACK",
    "HELI_LINK_STATS",
))  # fmt: skip
DECIMATED = {"HELI_CTRL_POS": 10.0}  # name -> at most this many frames per wall second, by default
CLIENT_TIMEOUT_S = 15.0
RECEIVE_BUFFER = 1 << 22  # bytes asked for the UDP socket (Linux caps it at net.core.rmem_max)
BUS_CAPACITY = 1 << 16  # bus samples the send thread may fall behind by (a lockstep run's ~2k a second)
VEHICLE_SYSID = 1  # the vehicle's system id (heli-autopilot's and heli-sim's --sysid default)
VEHICLE_SYSIDS = (VEHICLE_SYSID,)  # the vehicles a bridge knows before any has beaten
BRIDGE_TAG = b"bridge:"  # how every bridge's attachment starts: the frames it relayed from UDP


def _target_offsets() -> dict[int, tuple[int, int | None]]:
    """msgid -> payload offsets of (target_system, target_component or None), for targeted messages."""
    out = {}
    token = re.compile(r"(\d*)([a-zA-Z?])")
    for msgid, cls in dialect.load().mavlink_map.items():
        names = list(cls.ordered_fieldnames)
        if "target_system" not in names:
            continue
        tokens = token.findall(cls.unpacker.format.lstrip("<"))
        if len(tokens) != len(names):
            continue
        offsets, pos = {}, 0
        for name, (count, code) in zip(names, tokens, strict=True):
            offsets[name] = pos
            pos += struct.calcsize("<" + count + code)
        out[msgid] = (offsets["target_system"], offsets.get("target_component"))
    return out


def frame_target(frame, offsets) -> tuple[int, int] | None:
    """(target system, component) of a frame of a targeted message, None for other messages."""
    where = offsets.get(message_id(frame))
    if where is None:
        return None
    header = HEADER_V2 if frame[0] == MAGIC_V2 else HEADER_V1
    size = frame[1]  # MAVLink 2 trims trailing zeros: a field beyond the payload is 0

    def byte(offset):
        return frame[header + offset] if offset is not None and offset < size else 0

    return byte(where[0]), byte(where[1])


def signing_key(secret: str | bytes) -> bytes:
    """A 32-byte key from 64 hex digits, 32 raw bytes, or a passphrase (SHA-256, as MAVProxy's
    ``signing setup`` does)."""
    if isinstance(secret, bytes):
        if len(secret) != 32:
            raise ValueError("a raw MAVLink signing key is 32 bytes")
        return secret
    text = secret.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text)
        except ValueError:
            pass
    return hashlib.sha256(text.encode()).digest()


class UdpBridge:
    """Relays frames between ``bus`` and UDP MAVLink clients until :meth:`close`."""

    def __init__(
        self,
        bus: Bus,
        url: str,
        *,
        key: bytes | None = None,
        link_id: int = 0,
        pattern: str = "*",
        everything: bool = False,
        client_timeout: float = CLIENT_TIMEOUT_S,
        vehicle_sysids: Iterable[int] | None = VEHICLE_SYSIDS,
        serve_sysids: Iterable[int] | None = None,
    ):
        kind, _, where = url.partition(":")
        if kind not in ("udpin", "udpout", "udp", "udpbcast"):
            raise ValueError(f"the bridge speaks UDP only (udpin:HOST:PORT or udpout:HOST:PORT), not {url!r}")
        host, _, port = where.rpartition(":")
        try:
            address = (host or "127.0.0.1", int(port))
        except ValueError:
            raise ValueError(f"expected {kind}:HOST:PORT, got {url!r}") from None
        self.bus = bus
        self.url = url
        self.listening = kind in ("udpin", "udp")
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # a burst of datagrams (a parameter upload, a fuzzer) waits here while the receive thread waits for
        # the GIL: the kernel's default 208 KiB held ~270 small ones and dropped the rest unseen
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER)
        if self.listening:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.sock.bind(address)
        elif kind == "udpbcast":
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
        self.client_timeout = client_timeout
        self._clients: dict[tuple, float] = {} if self.listening else {address: float("inf")}
        self._systems: dict[tuple[int, int], tuple] = {}  # (sysid, compid) heard -> client address
        self._clients_lock = threading.Lock()
        self._greeted: set[tuple] = set()  # (client address, sysid): sent that vehicle's autopilot HEARTBEAT
        self._autopilot_beats: dict[int, tuple[float, bytes]] = {}  # sysid -> (monotonic time, its latest)
        self._out_lock = threading.Lock()  # the bus decoder and the signer, used by both threads
        self.udp_counters = LinkCounters()  # what came in from UDP
        self.bus_counters = LinkCounters()  # what came from the bus to go out
        self.sent_to_udp = 0
        self.sent_to_bus = 0
        self.send_errors = 0
        # None: no spoofing check at all (a bridge for tests of the autopilot's own checks)
        self._spoof_check = vehicle_sysids is not None
        self.vehicle_sysids: set[int] = set(vehicle_sysids or ())  # grows with every autopilot that beats
        self.serve_sysids = None if serve_sysids is None else frozenset(serve_sysids)
        self.spoofed = 0  # frames from UDP that claimed a vehicle's ids: dropped
        self._key = key
        self._udp_decoder = FrameDecoder(self.udp_counters, signing_key=key)
        self._bus_decoder = FrameDecoder(self.bus_counters)
        self._signer = FrameEncoder(bus.sysid, bus.compid, signing_key=key, link_id=link_id) if key else None
        self._tag = BRIDGE_TAG + uuid.uuid4().hex.encode()
        self._offsets = _target_offsets()
        self._everything = everything or pattern != "*"
        self._decimated = {} if self._everything else dict(DECIMATED)
        self._last_sent: dict[str, float] = {}
        # one subscription, so that each sender's frames go out in the order it sent them (one per name
        # reordered them: MISSION_CURRENT "complete" went out before the MISSION_ITEM_REACHED sent just
        # before it); what is not wanted is dropped by name before it is decoded. It holds every frame of
        # the run for seconds: a full FIFO subscription would hold up every subscriber of the session
        self._sub = bus.subscribe_frames(pattern, capacity=BUS_CAPACITY)
        self._stop = threading.Event()
        self._threads = [
            threading.Thread(target=self._udp_to_bus, name="bridge-udp-in", daemon=True),
            threading.Thread(target=self._bus_to_udp, name="bridge-udp-out", daemon=True),
        ]
        for t in self._threads:
            t.start()

    @property
    def counters(self) -> LinkCounters:
        return self.udp_counters

    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    def clients(self) -> list[tuple]:
        """The client addresses served now (expired ones dropped)."""
        now = time.monotonic()
        with self._clients_lock:
            gone = [a for a, seen in self._clients.items() if now - seen > self.client_timeout]
            for address in gone:
                del self._clients[address]
            if gone:
                self._systems = {s: a for s, a in self._systems.items() if a not in gone}
                self._greeted = {g for g in self._greeted if g[0] not in gone}
            return list(self._clients)

    def _udp_to_bus(self):
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self.sock], [], [], 0.1)
                if not ready:
                    continue
                datagram, address = self.sock.recvfrom(65535)
            except (OSError, ValueError):  # closed under us, or an ICMP error from a gone client
                if self._stop.is_set():
                    return
                continue
            messages = self._accepted(self._udp_decoder.decode_datagram(datagram))
            if not messages:
                continue  # nothing passed: not (or no longer because of this) a client
            if self.listening and address not in self._clients:
                self._greet(address)
            with self._clients_lock:
                if self.listening:
                    self._clients[address] = time.monotonic()
                for msg in messages:
                    self._systems[(msg.get_srcSystem(), msg.get_srcComponent())] = address
            for msg in messages:
                self.sent_to_bus += 1
                self.bus.publish_frame(
                    msg.get_type(),
                    bytes(msg.get_msgbuf()),
                    sysid=msg.get_srcSystem(),
                    compid=msg.get_srcComponent(),
                    attachment=self._tag,
                )

    def _greet(self, address) -> None:
        """Each vehicle's latest autopilot HEARTBEAT to a client seen for the first time, before it is in
        the table (so before any frame of the send thread reaches it)."""
        now = time.monotonic()
        for sysid, (seen, beat) in list(self._autopilot_beats.items()):
            frame = self._outgoing(beat) if now - seen <= self.client_timeout else None
            if frame is None:
                continue
            try:
                self.sock.sendto(frame, address)
            except OSError:
                self.send_errors += 1
                continue
            self.sent_to_udp += 1
            with self._clients_lock:
                self._greeted.add((address, sysid))

    def _accepted(self, messages: list) -> list:
        """The decoded frames that do not claim to come from a vehicle (the others counted)."""
        if not self._spoof_check:
            return messages
        vehicles = self.vehicle_sysids
        kept = [m for m in messages if m.get_srcSystem() not in vehicles]
        self.spoofed += len(messages) - len(kept)
        return kept

    def _destinations(self, frame) -> list[tuple]:
        clients = self.clients()
        target = frame_target(frame, self._offsets)
        if target is None or target[0] == 0 or len(clients) < 2:
            return clients
        with self._clients_lock:
            if target[1] == 0:
                found = {a for (sysid, _c), a in self._systems.items() if sysid == target[0]}
            else:
                found = {a for s, a in self._systems.items() if s == target}
        found &= set(clients)
        return list(found) if found else clients

    def _wanted(self, name: str) -> bool:
        if self._everything:
            return True
        period = self._decimated.get(name)
        if period is not None:
            now = time.monotonic()
            if now - self._last_sent.get(name, -1e9) < 1.0 / period:
                return False
            self._last_sent[name] = now
            return True
        return name in GCS_MESSAGES

    def _bus_frames(self):
        """The frames waiting on the bus, in arrival order; a poll every 5 ms (polling reads zenoh's
        channel directly: no thread hand-off per sample, which the run's per-frame batches would cost)."""
        items = list(iter(self._sub.try_recv, None))
        if not items:
            time.sleep(0.005)
        return items

    def _bus_to_udp(self):
        while not self._stop.is_set():
            for item in self._bus_frames():
                self._send(item)

    def _send(self, item) -> None:
        if item.attachment == self._tag:
            return
        if item.name == "HEARTBEAT" and item.compid == AUTOPILOT_COMPID and item.sysid not in self.vehicle_sysids:
            self._learn_vehicle(item)
        if self.serve_sysids is not None and item.sysid not in self.serve_sysids:
            return
        if not self._wanted(item.name):
            return
        frames = split_frames(item.frame)  # a per-frame bundle: its first frame is the key's message
        if item.name == "HEARTBEAT":
            self._send_heartbeat(item, frames[0])
            return
        for frame in frames if self._everything else frames[:1]:
            self._send_frame(frame)

    def _learn_vehicle(self, item) -> None:
        """A system whose autopilot beats on the bus is a vehicle, unless a bridge put the HEARTBEAT there (a UDP
        client claiming component 1, through this port or another bridge's, makes no vehicle of itself)."""
        if (item.attachment or b"").startswith(BRIDGE_TAG) or not 0 < item.sysid < GCS_SYSID:
            return
        self.vehicle_sysids = self.vehicle_sysids | {item.sysid}  # a new set: the receive thread reads it

    def _send_heartbeat(self, item, frame: bytes) -> None:
        """A vehicle's autopilot HEARTBEAT to every client (each then greeted for that vehicle); a
        HEARTBEAT of another component of a vehicle only to the clients greeted for it."""
        sysid = item.sysid
        if item.compid == AUTOPILOT_COMPID:
            self._autopilot_beats[sysid] = (time.monotonic(), frame)
            sent = self._send_frame(frame)
            with self._clients_lock:
                self._greeted.update((address, sysid) for address in sent)
        elif sysid in self.vehicle_sysids:
            with self._clients_lock:
                greeted = {address for address, s in self._greeted if s == sysid}
            self._send_frame(frame, only=greeted)
        else:
            self._send_frame(frame)

    def _outgoing(self, frame: bytes) -> bytes | None:
        """A bus frame as it goes to UDP (re-signed with the key), None for a bad one."""
        with self._out_lock:
            if self._signer is None:
                return frame if self._bus_decoder.validate(frame) is not None else None
            msg = self._bus_decoder.decode(frame)
            return None if msg is None else self._signer.repack_as_source(msg)

    def _send_frame(self, frame: bytes, only: set | None = None) -> list[tuple]:
        """Send ``frame`` to its destinations (those in ``only``, if given); returns where it went."""
        frame = self._outgoing(frame)
        if frame is None:
            return []
        sent = []
        for address in self._destinations(frame):
            if only is not None and address not in only:
                continue
            self.sent_to_udp += 1  # counted first: a reader of the counter may have the datagram already
            try:
                self.sock.sendto(frame, address)
                sent.append(address)
            except OSError:  # a client that went away (ICMP unreachable): it expires
                self.sent_to_udp -= 1
                self.send_errors += 1
        return sent

    def close(self, timeout: float = 2.0) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout)
        self._sub.close()
        self.sock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def start_bridge(
    bus: Bus,
    url: str,
    *,
    key: str | bytes | None = None,
    link_id: int = 0,
    pattern: str = "*",
    everything: bool = False,
    client_timeout: float = CLIENT_TIMEOUT_S,
    vehicle_sysids: Iterable[int] | None = VEHICLE_SYSIDS,
    serve_sysids: Iterable[int] | None = None,
) -> UdpBridge:
    """Open a UDP endpoint for ``bus`` (e.g. ``udpin:127.0.0.1:14550``) and relay until closed.

    ``key``: MAVLink 2 signing key (see :func:`signing_key`); ``pattern``: which bus frames go out
    (a message name or a key expression relative to the run; default: the ground-station set,
    ``everything=True``: all); ``vehicle_sysids``: frames from UDP claiming one of these system ids (or of
    any vehicle heard since) are dropped (None: no check); ``serve_sysids``: only these systems' frames go
    out (None: every system's)."""
    raw_key = None if key is None else signing_key(key)
    return UdpBridge(
        bus,
        url,
        key=raw_key,
        link_id=link_id,
        pattern=pattern,
        everything=everything,
        client_timeout=client_timeout,
        vehicle_sysids=vehicle_sysids,
        serve_sysids=serve_sysids,
    )
