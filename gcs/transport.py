"""How the ground station reaches a vehicle: the zenoh bus of a run, or any mavutil connection.

Both transports offer the same three calls: ``send(msg)``, ``poll()`` (every message that
arrived since the last poll, oldest first, never blocking) and ``close()``, plus ``mav`` for
the ``*_encode`` helpers of the heli dialect. URLs:

    zenoh[:RUN_ID[@ENDPOINT]][?mode=client]
                                the bus of a run, e.g. ``zenoh:demo@tcp/127.0.0.1:7447``
                                (defaults: run id ``default``, endpoint ``tcp/127.0.0.1:7447``). As a
                                peer (the default) the station also listens on loopback so that the
                                run's other peers link to it; ``?mode=client`` makes it a zenoh client
                                of the endpoint only, listening nowhere: a station on another host
                                behind a firewall, or one that must open no port (everything it hears
                                and sends goes through the endpoint's session)
    udpout:HOST:PORT, udpin:HOST:PORT, tcp:HOST:PORT, ...   a mavutil connection string, e.g. the
                                UDP bridge of ``heli-sitl run --udp udpin:127.0.0.1:14550``
                                is reached with ``udpout:127.0.0.1:14550``

On the bus the microservices' messages come from the vehicle's autopilot on one subscription
(``bus.subscribe(..., names=...)``), so they are polled in the order it sent them, across message names
(a MISSION_ACK before the MISSION_COUNT that followed it); its 1 kHz controller streams are skipped by
name before decoding. Telemetry comes on subscriptions of its own (and ``extra`` names, e.g. the
controller's HELI_CTRL_POS), polled after the replies. Of the controller's internals (:data:`NEWEST_ONLY`, at the
control rate) a poll gives the newest message only. A transport not polled for minutes loses its
oldest messages rather than hold up the bus. The simulated clock and the simulator's pacing
are read from the simulator's own keys only (:class:`SimulatorClock`); a SYSTEM_TIME on any other key
is never polled, only counted in ``ignored_clock``.
"""

from __future__ import annotations

import socket
import uuid

from helisitl.protocol import dialect
from helisitl.protocol.constants import AUTOPILOT_COMPID, GCS_COMPID, GCS_SYSID, SIM_COMPID
from helisitl.protocol.frames import FrameDecoder, LinkCounters, split_frames

DEFAULT_RUN_ID, DEFAULT_ENDPOINT = "default", "tcp/127.0.0.1:7447"
# the microservices' messages (commands, missions, the heli services, and the heartbeat that shows a mode
# set): one subscription, so the autopilot's replies are polled in the order it sent them
SERVICE_MESSAGES = (
    "HEARTBEAT", "STATUSTEXT", "COMMAND_ACK", "GPS_GLOBAL_ORIGIN", "MISSION_COUNT", "MISSION_REQUEST_INT",
    "MISSION_REQUEST", "MISSION_ITEM_INT", "MISSION_ACK", "MISSION_CURRENT", "MISSION_ITEM_REACHED",
    "HELI_BOUNDARY", "HELI_BOUNDARY_ACK", "HELI_TRAJECTORY_ACK",
)  # fmt: skip
TELEMETRY_MESSAGES = ("LOCAL_POSITION_NED", "ATTITUDE", "GLOBAL_POSITION_INT")  # one subscription per name
VEHICLE_MESSAGES = SERVICE_MESSAGES + TELEMETRY_MESSAGES
CLOCK_MESSAGES = ("SYSTEM_TIME", "NAMED_VALUE_FLOAT")  # from the simulator: the simulated clock, its pacing
# samples the service subscription holds between two polls: every key of the autopilot reaches it (~150 a
# simulated second in a hover, ~5 of them taken): 7 minutes of a hover at 1x, 15 s in lockstep at 30x.
# Rings (the oldest go first), as the telemetry's: a full FIFO channel holds up its whole session, every
# other subscriber and a bridge on it starving (a station's vehicle unpolled between tests under load:
# heli-gcs over UDP heard nothing)
SERVICE_CAPACITY = 1 << 16
# The lossy subscriptions are zenoh rings: a ring's head walks over all its slots as samples come and go, even
# with one sample held, and each slot it has touched stays resident (~240 bytes): a 4096-slot ring grew a
# station by ~1 MB over its first 4096 samples, four of them a telemetry reader by ~5-8 MB in a soak's first
# simulated minutes. 512 slots hold 25 simulated s of 20 Hz telemetry, 10 s of the 50 Hz clock.
TELEMETRY_CAPACITY = 512
CLOCKS_CAPACITY = 512  # SYSTEM_TIMEs of every key held between two reads (the newest kept)
# The controller's internals come at the control rate (HELI_CTRL_POS: 250 frames a simulated second in samples of
# 24) and a station shows the newest (Vehicle.last). Decoded all, they were 86% of a telemetry reader's messages at
# ~3.4 kB of Python objects and ~150 us each; a poll late on a loaded machine drained up to 1024 of them at once
# (3.4 MB), and each backlog longer than the last left the reader's resident memory a step higher (freed, not all
# given back to the system): +5 MB over a soak hour (bench/soak.py's ``reader``). Of these names a poll decodes
# the newest frame only, and zenoh holds a few samples of them, not a backlog.
NEWEST_ONLY = frozenset({"HELI_CTRL_POS", "HELI_CTRL_ATT", "HELI_CTRL_USER"})
NEWEST_CAPACITY = 4


class SimulatorClock:
    """The simulator's SYSTEM_TIMEs, from its own key only (``<sysid>/<SIM_COMPID>/mav/SYSTEM_TIME``), off
    one subscription to every SYSTEM_TIME of the run: each on another key is counted in ``ignored`` and
    never decoded. Anyone on the bus, or a UDP client through the bridge (which publishes under the frame's
    source ids and drops those claiming the vehicle's), can send one; one at t = 4e12 s once stopped a run."""

    def __init__(self, bus, sysid: int = 1, capacity: int = CLOCKS_CAPACITY):
        self.key = (sysid, SIM_COMPID)
        self.ignored = 0
        self._frames = bus.subscribe_frames("SYSTEM_TIME", capacity=capacity, lossy=True)
        self._decoder = FrameDecoder(LinkCounters(), signing_key=bus.config.signing_key)

    def drain(self) -> list:
        """The simulator's SYSTEM_TIMEs since the last call, oldest first (those the subscription held)."""
        out = []
        for f in iter(self._frames.try_recv, None):
            if (f.sysid, f.compid) != self.key:
                self.ignored += 1
            elif (msg := self._decoder.decode(f.frame)) is not None:
                out.append(msg)
        return out

    def close(self) -> None:
        self._frames.close()


class NewestMessage:
    """The newest message of one key since the last :meth:`drain`, off raw samples: the last good frame of the
    newest sample is decoded (CRC, and the signature when the bus signs; refusals counted in ``counters``), the
    samples before it are dropped undecoded and counted in ``skipped``."""

    def __init__(self, bus, pattern: str, capacity: int = NEWEST_CAPACITY):
        self.counters = LinkCounters()
        self.skipped = 0
        self._frames = bus.subscribe_frames(pattern, capacity=capacity, lossy=True)
        self._decoder = FrameDecoder(self.counters, signing_key=bus.config.signing_key)

    def drain(self, limit: int = 1) -> list:
        """``[newest]``, or ``[]`` when nothing decodable came (``limit`` is there for the subscriptions' call)."""
        samples = self._frames.drain_raw()
        for taken, (_key, payload) in enumerate(reversed(samples)):
            for frame in reversed(split_frames(payload)):
                msg = self._decoder.decode(frame)
                if msg is not None:
                    self.skipped += len(samples) - 1 - taken
                    return [msg]
        self.skipped += len(samples)
        return []

    def close(self) -> None:
        self._frames.close()


class BusTransport:
    def __init__(self, bus, target_system: int = 1, extra: tuple = (), own_bus: bool = False,
                 target_component: int = AUTOPILOT_COMPID):  # fmt: skip
        self.bus, self.mav = bus, bus.mav
        self._own = own_bus
        source = f"{target_system}/{target_component}"
        self._services = bus.subscribe(f"{source}/mav/*", names=SERVICE_MESSAGES,
                                       capacity=SERVICE_CAPACITY, lossy=True)  # fmt: skip
        # telemetry (tens of samples a simulated second; HELI_CTRL_POS: ten of 24 frames each) apart: a station
        # that falls behind on a loaded machine reads its replies first, not after seconds of positions
        self._telemetry = [self._telemetry_subscription(bus, f"{source}/mav/{n}", n)
                           for n in TELEMETRY_MESSAGES + tuple(extra)]  # fmt: skip
        self.clock = SimulatorClock(bus, target_system)
        self._pacing = bus.subscribe(f"{target_system}/{SIM_COMPID}/mav/NAMED_VALUE_FLOAT", capacity=16, lossy=True)

    @staticmethod
    def _telemetry_subscription(bus, pattern: str, name: str):
        if name in NEWEST_ONLY:
            return NewestMessage(bus, pattern)
        return bus.subscribe(pattern, capacity=TELEMETRY_CAPACITY, lossy=True)

    @property
    def ignored_clock(self) -> int:
        """SYSTEM_TIMEs on keys other than the simulator's, never polled."""
        return self.clock.ignored

    @classmethod
    def open(cls, run_id: str = DEFAULT_RUN_ID, endpoint: str = DEFAULT_ENDPOINT, target_system: int = 1,
             extra: tuple = (), mode: str = "peer") -> BusTransport:  # fmt: skip
        return cls(open_bus(run_id, endpoint, mode), target_system, extra, own_bus=True)

    def send(self, msg) -> None:
        self.bus.publish(msg)

    def poll(self) -> list:
        """The autopilot's replies in the order it sent them, its telemetry (in order per name; the newest only
        of :data:`NEWEST_ONLY`), then the simulator's clock."""
        out = self._services.drain(4096)
        for sub in self._telemetry:
            out += sub.drain(1024)
        return [*out, *self.clock.drain(), *self._pacing.drain(1024)]

    def close(self) -> None:
        for sub in (self._services, *self._telemetry, self.clock, self._pacing):
            sub.close()
        if self._own:
            self.bus.close()


def open_bus(run_id: str = DEFAULT_RUN_ID, endpoint: str = DEFAULT_ENDPOINT, mode: str = "peer"):
    """A ground station's session on a run's bus (system GCS_SYSID), connected to ``endpoint``: a peer that
    also listens on loopback (the other peers link to it), or (``mode="client"``) a client listening nowhere."""
    from helisitl.transport import bus as busmod

    if mode == "client":
        config = busmod.BusConfig(mode="client", connect=(endpoint,), listen=())
    else:
        config = busmod.BusConfig(connect=(endpoint,))  # and listen, so that the other peers can link to us
    return busmod.Bus(run_id, GCS_SYSID, GCS_COMPID, f"gcs-{uuid.uuid4().hex[:6]}", config)


class MavutilTransport:
    def __init__(self, url: str, source_system: int = GCS_SYSID, source_component: int = GCS_COMPID):
        self.conn = dialect.mavlink_connection(url, source_system=source_system, source_component=source_component)
        self.mav = self.conn.mav
        self.url = url
        if url.startswith("udpout:"):
            _bind_stable_port(self.conn.port, url)
        # a udpout peer (the bridge's udpin) learns where to answer from our first datagram; a
        # HEARTBEAT of a non-GCS type does that without arming the autopilot's GCS-lost failsafe
        self.conn.mav.heartbeat_send(18, 8, 0, 0, 0)  # MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID

    def send(self, msg) -> None:
        self.conn.mav.send(msg)

    def poll(self) -> list:
        out = []
        while (msg := self.conn.recv_match(blocking=False)) is not None:
            if msg.get_type() != "BAD_DATA":
                out.append(msg)
        return out

    def close(self) -> None:
        self.conn.close()


UDPOUT_PORT_OFFSET = 100


def _bind_stable_port(sock, url: str) -> None:
    """Send from the same local port (the destination's + 100) on every invocation.

    A pymavlink ``udpin`` endpoint (the bridge) remembers every address that ever sent to it and
    writes each frame to all of them; a dead address answers with ICMP errors that abort its
    writes. One-shot CLI calls from fresh ephemeral ports would pile such addresses up, so they
    reuse one. Falls back to an ephemeral port when that one is busy (say, a ``watch`` running)."""
    host, _, port = url[len("udpout:") :].rpartition(":")
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind(("127.0.0.1" if host in ("127.0.0.1", "localhost") else "", int(port) + UDPOUT_PORT_OFFSET))
    except (OSError, ValueError, OverflowError):
        pass


ZENOH_MODES = ("peer", "client")


def parse_url(url: str) -> tuple[str, str, str, str] | None:
    """('zenoh', run_id, endpoint, mode) for a bus URL, None for a mavutil string; ValueError naming what is
    wrong in a bus URL's query."""
    if url != "zenoh" and not url.startswith(("zenoh:", "zenoh?")):
        return None
    rest = url[len("zenoh") :].removeprefix(":")
    rest, _, query = rest.partition("?")
    mode = "peer"
    for item in filter(None, query.split("&")):
        key, _, value = item.partition("=")
        if key != "mode" or value not in ZENOH_MODES:
            raise ValueError(f"bus URL {url!r}: unknown option {item!r} (the one option is mode=peer|client)")
        mode = value
    run_id, _, endpoint = rest.partition("@")
    return "zenoh", run_id or DEFAULT_RUN_ID, endpoint or DEFAULT_ENDPOINT, mode


def connect(url: str, target_system: int = 1, extra: tuple = ()):
    parsed = parse_url(url)
    if parsed is not None:
        return BusTransport.open(parsed[1], parsed[2], target_system, extra, mode=parsed[3])
    return MavutilTransport(url)
