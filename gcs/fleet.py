"""A fleet: the vehicles seen on one link (their autopilots' HEARTBEATs) and the same operation asked of several.

    from gcs import Fleet, MissionItem
    with Fleet.connect("zenoh:RUN_ID@tcp/127.0.0.1:7447") as fleet:    # or "udpout:127.0.0.1:14550"
        fleet.wait_for(3, timeout=30)                                  # system ids 1..3 have beaten
        answers = fleet.boundaries_set("X", lower="-5", upper="5")     # sysid -> Answer
        fleet.vehicle(2).mission.upload([MissionItem.waypoint(3, 0, -10)])

A vehicle is a system whose autopilot (component 1) sends HEARTBEATs. ``fleet.vehicle(sysid)`` is a
:class:`~gcs.vehicle.Vehicle` addressing that system only (its own simulated clock: each vehicle's simulator).
A fleet operation is asked of each vehicle in turn and answered per vehicle (:class:`Answer`: accepted, or
refused with the vehicle's result code, or no answer): one vehicle refusing or not answering changes nothing
for the others, and each vehicle's own check (an invalid boundary refused, the previous one kept) is its own.

Waiting for vehicles to appear is in wall seconds (a fleet has no one clock before it has a vehicle); every
wait on a vehicle is in that vehicle's simulated time, as for a single one.

On the bus each vehicle has its own subscriptions (its keys ``<sysid>/...``); over a mavutil URL (a UDP
bridge serving every vehicle on one port) the fleet shares one connection and hands each vehicle the frames
its system sent (:class:`SharedLink`).
"""

from __future__ import annotations

import dataclasses
import time
from collections import deque

from helisitl.protocol.constants import AUTOPILOT_COMPID, MAV_MODE_FLAG_SAFETY_ARMED, MAV_TYPE_GCS, MODE_NAMES

from .errors import Refused, TimedOut
from .transport import BusTransport, MavutilTransport, open_bus, parse_url
from .vehicle import Vehicle

HEARTBEATS_CAPACITY = 256  # autopilot HEARTBEATs held between two polls (1 Hz per vehicle)
HELD_PER_SYSTEM = 4096  # frames of one system held over a shared link until its vehicle polls them


@dataclasses.dataclass(frozen=True)
class Answer:
    """One vehicle's answer to a fleet operation: ``code`` is its result code (None when it did not answer)."""

    sysid: int
    accepted: bool
    code: int | None
    text: str

    @classmethod
    def of(cls, sysid: int, call) -> Answer:
        try:
            call()
        except Refused as exc:
            return cls(sysid, False, exc.code, str(exc))
        except TimedOut as exc:
            return cls(sysid, False, None, str(exc))
        return cls(sysid, True, 0, "accepted")


def is_vehicle_heartbeat(msg) -> bool:
    """An autopilot's HEARTBEAT (component 1, not a ground station's)."""
    return msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == AUTOPILOT_COMPID and msg.type != MAV_TYPE_GCS


class SharedLink:
    """One mavutil connection for several vehicles: ``view(sysid)`` is a transport with the frames that system
    sent (and every frame's HEARTBEAT noted for the fleet); frames of a system nobody polls are held, the
    oldest dropped beyond :data:`HELD_PER_SYSTEM`."""

    def __init__(self, url: str):
        self.link = MavutilTransport(url)
        self.mav = self.link.mav
        self._held: dict[int, deque] = {}
        self.heartbeats: list = []

    def pump(self) -> None:
        for msg in self.link.poll():
            sysid = msg.get_srcSystem()
            self._held.setdefault(sysid, deque(maxlen=HELD_PER_SYSTEM)).append(msg)
            if is_vehicle_heartbeat(msg):
                self.heartbeats.append(msg)

    def take(self, sysid: int) -> list:
        self.pump()
        held = self._held.get(sysid)
        if not held:
            return []
        out = list(held)
        held.clear()
        return out

    def take_heartbeats(self) -> list:
        self.pump()
        out, self.heartbeats = self.heartbeats, []
        return out

    def view(self, sysid: int) -> SharedView:
        return SharedView(self, sysid)

    def close(self) -> None:
        self.link.close()


class SharedView:
    """A vehicle's transport over a :class:`SharedLink` (closing it leaves the link open)."""

    def __init__(self, shared: SharedLink, sysid: int):
        self.shared, self.sysid, self.mav = shared, sysid, shared.mav

    def send(self, msg) -> None:
        self.shared.link.send(msg)

    def poll(self) -> list:
        return self.shared.take(self.sysid)

    def close(self) -> None:
        pass


class BusHeartbeats:
    """Every autopilot's HEARTBEAT on a run's bus (key ``*/1/mav/HEARTBEAT``)."""

    def __init__(self, bus):
        self._sub = bus.subscribe(f"*/{AUTOPILOT_COMPID}/mav/HEARTBEAT", capacity=HEARTBEATS_CAPACITY, lossy=True)

    def take_heartbeats(self) -> list:
        return [m for m in self._sub.drain(HEARTBEATS_CAPACITY) if is_vehicle_heartbeat(m)]

    def close(self) -> None:
        self._sub.close()


class Fleet:
    """The vehicles on one link; ``vehicle_kw`` go to each :class:`~gcs.vehicle.Vehicle` (wall_factor, ...)."""

    def __init__(self, make_transport, heartbeats, *, closing=(), vehicles: dict | None = None, **vehicle_kw):
        self._make_transport = make_transport  # sysid -> a transport addressing that system
        self._heartbeats = heartbeats
        self._closing = closing  # what the fleet opened and closes last (its bus, its connection)
        self._vehicle_kw = vehicle_kw
        self._vehicles: dict[int, Vehicle] = dict(vehicles or {})  # given ones are the fleet's to close
        self.seen: dict[int, object] = {}  # sysid -> its autopilot's latest HEARTBEAT

    @classmethod
    def connect(cls, url: str = "zenoh", *, extra: tuple = (), **vehicle_kw) -> Fleet:
        """A fleet on the bus of a run (``zenoh[:RUN_ID[@ENDPOINT]][?mode=client]``) or a mavutil URL (one UDP
        port)."""
        parsed = parse_url(url)
        if parsed is None:
            shared = SharedLink(url)
            return cls(shared.view, shared, closing=(shared,), **vehicle_kw)
        bus = open_bus(parsed[1], parsed[2], parsed[3])
        return cls.on_bus(bus, extra=extra, closing=(bus,), **vehicle_kw)

    @classmethod
    def on_bus(cls, bus, *, extra: tuple = (), closing=(), vehicles: dict | None = None, **vehicle_kw) -> Fleet:
        """A fleet on an open bus (the caller's: it stays open when the fleet closes, unless in ``closing``);
        ``vehicles``: sysid -> a Vehicle already on that bus, taken as the fleet's."""
        heartbeats = BusHeartbeats(bus)
        return cls(lambda sysid: BusTransport(bus, sysid, extra), heartbeats, closing=(heartbeats, *closing),
                   vehicles=vehicles, **vehicle_kw)  # fmt: skip

    # -- the vehicles ---------------------------------------------------------------------------
    def poll(self) -> dict[int, object]:
        """Take in the HEARTBEATs that came; :attr:`seen` (sysid -> the latest), in system id order."""
        for msg in self._heartbeats.take_heartbeats():
            self.seen[msg.get_srcSystem()] = msg
        self.seen = dict(sorted(self.seen.items()))
        return self.seen

    def sysids(self) -> list[int]:
        return list(self.poll())

    def wait_for(self, wanted, timeout: float = 30.0) -> list[int]:
        """Until ``wanted`` vehicles (a number, or these system ids) have beaten; their system ids. TimedOut
        after ``timeout`` wall seconds, naming those seen."""
        deadline = time.monotonic() + timeout
        while True:
            seen = self.sysids()
            if isinstance(wanted, int):
                if len(seen) >= wanted:
                    return seen
            elif set(wanted) <= set(seen):
                return sorted(wanted)
            if time.monotonic() >= deadline:
                raise TimedOut(f"vehicles: {wanted!r} wanted, seen {seen or 'none'} after {timeout:g} s wall")
            time.sleep(0.05)

    def vehicle(self, sysid: int) -> Vehicle:
        """The vehicle of system ``sysid`` (made on first use, closed with the fleet)."""
        if not 1 <= sysid <= 254:
            raise ValueError(f"a vehicle's system id is 1..254, got {sysid}")
        if sysid not in self._vehicles:
            self._vehicles[sysid] = Vehicle(self._make_transport(sysid), sysid, **self._vehicle_kw)
        return self._vehicles[sysid]

    def summary(self, sysid: int) -> dict:
        """What ``heli-gcs vehicles`` prints of one: mode, armed, position (None until heard), its time."""
        beat = self.seen.get(sysid)
        v = self._vehicles.get(sysid)
        pos = None if v is None else v.last.get("LOCAL_POSITION_NED")
        return {
            "sysid": sysid,
            "mode": None if beat is None else MODE_NAMES.get(beat.custom_mode, str(beat.custom_mode)),
            "armed": None if beat is None else bool(beat.base_mode & MAV_MODE_FLAG_SAFETY_ARMED),
            "position": None if pos is None else [round(pos.x, 3), round(pos.y, 3), round(pos.z, 3)],
            "time": None if v is None else v.time(),
        }

    # -- operations on several -------------------------------------------------------------------
    def each(self, operation, sysids=None) -> dict[int, Answer]:
        """``operation(vehicle)`` for each of ``sysids`` (default: every vehicle seen), in turn; sysid -> Answer."""
        chosen = self.sysids() if sysids is None else sorted(set(sysids))
        return {sysid: Answer.of(sysid, lambda s=sysid: operation(self.vehicle(s))) for sysid in chosen}

    def boundaries_set(self, axis, lower, upper, at: float | None = None, sysids=None,
                       timeout_sim: float = 10.0) -> dict[int, Answer]:  # fmt: skip
        """The same bounds of one axis to several vehicles (text or Signal; degrees for angles)."""
        return self.each(lambda v: v.boundaries.set(axis, lower, upper, at=at, timeout_sim=timeout_sim), sysids)

    def mission_upload(self, items, sysids=None, timeout_sim: float = 10.0) -> dict[int, Answer]:
        """The same mission to several vehicles."""
        items = list(items)
        return self.each(lambda v: v.mission.upload(items, timeout_sim=timeout_sim), sysids)

    def close(self) -> None:
        for v in self._vehicles.values():
            v.close()
        for thing in self._closing:
            thing.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
