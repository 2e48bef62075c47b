"""How the ground station reaches a vehicle: the zenoh bus of a run, or any mavutil connection.

Both transports offer the same three calls: ``send(msg)``, ``poll()`` (every message that
arrived since the last poll, oldest first, never blocking) and ``close()``, plus ``mav`` for
the ``*_encode`` helpers of the heli dialect. URLs:

    zenoh[:RUN_ID[@ENDPOINT]]   the bus of a run, e.g. ``zenoh:demo@tcp/127.0.0.1:7447``
                                (defaults: run id ``default``, endpoint ``tcp/127.0.0.1:7447``)
    udpout:HOST:PORT, udpin:HOST:PORT, tcp:HOST:PORT, ...   a mavutil connection string, e.g. the
                                UDP bridge of ``heli-sitl run --udp udpin:127.0.0.1:14550``
                                is reached with ``udpout:127.0.0.1:14550``

On the bus the messages a ground station needs come from the vehicle's system on one subscription
(``bus.subscribe(..., names=...)``), so one sender's messages are polled in the order it sent them,
across message names (a MISSION_ACK before the MISSION_COUNT that followed it); the 1 kHz state and
controller streams are skipped by name before decoding, unless asked for with ``extra``. The simulated
clock and the simulator's pacing are read from the simulator's own keys only
(``<sysid>/<SIM_COMPID>/mav/SYSTEM_TIME``); a SYSTEM_TIME on any other key is never polled, only
counted in ``ignored_clock`` (anyone on the bus, or a UDP client through the bridge, can send one).
"""

from __future__ import annotations

import socket
import uuid

from helisitl.protocol import dialect
from helisitl.protocol.constants import GCS_COMPID, GCS_SYSID, SIM_COMPID

DEFAULT_RUN_ID, DEFAULT_ENDPOINT = "default", "tcp/127.0.0.1:7447"
VEHICLE_MESSAGES = (
    "HEARTBEAT", "STATUSTEXT", "COMMAND_ACK", "LOCAL_POSITION_NED", "ATTITUDE", "GLOBAL_POSITION_INT",
    "GPS_GLOBAL_ORIGIN", "MISSION_COUNT", "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ITEM_INT",
    "MISSION_ACK", "MISSION_CURRENT", "MISSION_ITEM_REACHED", "HELI_BOUNDARY", "HELI_BOUNDARY_ACK",
    "HELI_TRAJECTORY_ACK",
)  # fmt: skip
CLOCK_MESSAGES = ("SYSTEM_TIME", "NAMED_VALUE_FLOAT")  # from the simulator: the simulated clock, its pacing
# samples the ordered subscription holds between two polls: every key of the vehicle's system reaches it
# (~240 a simulated second in a hover, ~100 of them taken), so about a minute without a poll
ORDERED_CAPACITY = 1 << 14
OTHER_CLOCKS_CAPACITY = 1024  # SYSTEM_TIMEs of other keys held between two polls (the newest kept)


class BusTransport:
    def __init__(self, bus, target_system: int = 1, extra: tuple = (), own_bus: bool = False):
        self.bus, self.mav = bus, bus.mav
        self._own = own_bus
        self.clock_key = (target_system, SIM_COMPID)
        self.ignored_clock = 0  # SYSTEM_TIMEs on keys other than the simulator's, never polled
        names = VEHICLE_MESSAGES + tuple(extra)
        self._ordered = bus.subscribe(f"{target_system}/*/mav/*", names=names, capacity=ORDERED_CAPACITY)
        self._clock = [bus.subscribe(f"{target_system}/{SIM_COMPID}/mav/{n}", capacity=16, lossy=True)
                       for n in CLOCK_MESSAGES]  # fmt: skip
        self._other_clocks = bus.subscribe_frames("SYSTEM_TIME", capacity=OTHER_CLOCKS_CAPACITY, lossy=True)

    @classmethod
    def open(cls, run_id: str = DEFAULT_RUN_ID, endpoint: str = DEFAULT_ENDPOINT, target_system: int = 1,
             extra: tuple = ()) -> BusTransport:  # fmt: skip
        from helisitl.transport import bus as busmod

        config = busmod.BusConfig(connect=(endpoint,))  # and listen, so that the other peers can link to us
        name = f"gcs-{uuid.uuid4().hex[:6]}"
        bus = busmod.Bus(run_id, GCS_SYSID, GCS_COMPID, name, config)
        return cls(bus, target_system, extra, own_bus=True)

    def send(self, msg) -> None:
        self.bus.publish(msg)

    def poll(self) -> list:
        """The vehicle's messages in arrival order (each sender's in its order), then the simulator's clock."""
        self.ignored_clock += sum(1 for f in iter(self._other_clocks.try_recv, None)
                                  if (f.sysid, f.compid) != self.clock_key)  # fmt: skip
        out = self._ordered.drain(4096)
        for sub in self._clock:
            out.extend(sub.drain(1024))
        return out

    def close(self) -> None:
        for sub in (self._ordered, *self._clock, self._other_clocks):
            sub.close()
        if self._own:
            self.bus.close()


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


def parse_url(url: str) -> tuple[str, str, str] | None:
    """('zenoh', run_id, endpoint) for a bus URL, None for a mavutil string."""
    if url != "zenoh" and not url.startswith("zenoh:"):
        return None
    rest = url[len("zenoh:") :] if url.startswith("zenoh:") else ""
    run_id, _, endpoint = rest.partition("@")
    return "zenoh", run_id or DEFAULT_RUN_ID, endpoint or DEFAULT_ENDPOINT


def connect(url: str, target_system: int = 1, extra: tuple = ()):
    parsed = parse_url(url)
    if parsed is not None:
        return BusTransport.open(parsed[1], parsed[2], target_system, extra)
    return MavutilTransport(url)
