"""The scripting API: a vehicle handle with one object per service (in the spirit of MAVSDK-Python).
The handle receives, keeps the clock and waits; the services are modules of their own (``mission``,
``commands``: boundaries, trajectory, action; ``telemetry``; ``texts``: STATUSTEXT joining).

    from gcs import Vehicle, MissionItem
    with Vehicle.connect("udpout:127.0.0.1:14550") as v:      # or "zenoh:RUN_ID@tcp/127.0.0.1:7447"
        v.mission.upload([MissionItem.waypoint(10, 0, -10), MissionItem.waypoint(10, 10, -10)])
        v.action.arm(); v.action.set_mode("mission")
        v.mission.wait_reached(1, timeout_sim=60)
        v.boundaries.set("X", lower="3 + 0.6*cos(0.02*t)", upper="14 + sin(0.1*t)")
        v.wait_until(lambda v: v.telemetry.position()[0] > 3, timeout_sim=30)

Every call returns or raises: :class:`Refused` (the vehicle said no; ``.code`` is its result
code and the message names it) or :class:`TimedOut` (no answer; the message says after how
much simulated time). Timeouts are in simulated seconds, with a wall-clock safety limit for a clock
that does not run (``wall_factor`` x the timeout + ``wall_grace`` s). Only the simulator moves the
clock: its SYSTEM_TIME (system ``target_system``, component SIM_COMPID; on the bus, its own key). Every
other SYSTEM_TIME, whoever sent it, is ignored and counted in ``ignored_clock``; telemetry stamps
never move it either. Protocol re-sends (MISSION_COUNT, item requests) are
paced in wall time like the autopilot's, since they are about the link.

No HEARTBEAT of type GCS is sent unless ``gcs_heartbeat=True``: the autopilot arms its
ground-station-lost failsafe on the first one, and a one-shot command-line call would set it
off seconds after it exits.

STATUSTEXT longer than one frame arrives in MAVLink 2 chunks (id, chunk_seq) and is joined
before it goes into ``texts`` (the newest 500); ``texts_received`` counts every text ever received,
so a reader can tell what is new once the deque is full.
"""

from __future__ import annotations

import time
from collections import deque

from helisitl.protocol.constants import (
    MAV_AUTOPILOT_INVALID,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_NAMES,
    MAV_STATE_ACTIVE,
    MAV_TYPE_GCS,
    SIM_COMPID,
)
from helisitl.transport.memory import Trimmer

from .commands import ANGLE_AXES, ActionService, BoundaryService, TrajectoryService, as_signal, axis_index
from .errors import Refused, TimedOut
from .mission import MissionService
from .telemetry import TelemetryService
from .texts import MAX_PENDING_TEXTS, TextAssembler
from .transport import connect as connect_transport

# importable from here as before the services had modules of their own
__all__ = ["ANGLE_AXES", "MAX_PENDING_TEXTS", "ActionService", "BoundaryService", "MissionService",
           "TelemetryService", "TextAssembler", "TrajectoryService", "Vehicle", "as_signal", "axis_index"]  # fmt: skip
RESEND_S = 1.0  # wall seconds before a protocol request is sent again
MAX_RESENDS = 5


class Vehicle:
    def __init__(self, transport, target_system: int = 1, target_component: int = 1, *, gcs_heartbeat: bool = False,
                 wall_factor: float = 4.0, wall_grace: float = 10.0):  # fmt: skip
        self.transport, self.mav = transport, transport.mav
        self.target = (target_system, target_component)
        self.gcs_heartbeat, self.wall_factor, self.wall_grace = gcs_heartbeat, wall_factor, wall_grace
        self.sim_us: int | None = None
        self._ignored_clock = 0  # SYSTEM_TIMEs polled that were not the simulator's
        self.last: dict = {}
        self.reached: list[int] = []
        self.texts: deque = deque(maxlen=500)
        self.texts_received = 0  # every text so far: ``texts`` keeps only the newest
        self._assembler = TextAssembler()
        self._seq = 0
        self._beat_at = 0.0
        self._trimmer = Trimmer()  # a station left attached for hours gives back what its backlogs took
        self.mission = MissionService(self)
        self.boundaries = BoundaryService(self)
        self.trajectory = TrajectoryService(self)
        self.action = ActionService(self)
        self.telemetry = TelemetryService(self)

    @classmethod
    def connect(cls, url: str = "zenoh", *, target_system: int = 1, extra: tuple = (), **kw) -> Vehicle:
        return cls(connect_transport(url, target_system, extra), target_system, **kw)

    def close(self) -> None:
        self.transport.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- receiving --------------------------------------------------------------------------
    def from_vehicle(self, msg) -> bool:
        return (msg.get_srcSystem(), msg.get_srcComponent()) == self.target

    def for_me(self, msg) -> bool:
        """An answer addressed to us (or to everyone)."""
        return getattr(msg, "target_system", 0) in (0, self.mav.srcSystem) and self.from_vehicle(msg)

    def from_simulator(self, msg) -> bool:
        return (msg.get_srcSystem(), msg.get_srcComponent()) == (self.target[0], SIM_COMPID)

    @property
    def ignored_clock(self) -> int:
        """SYSTEM_TIMEs not from the simulator, ignored: those polled and those the transport kept back."""
        return self._ignored_clock + getattr(self.transport, "ignored_clock", 0)

    def _note(self, msg) -> None:
        kind = msg.get_type()
        if kind == "SYSTEM_TIME":
            self._note_clock(msg)
            return
        if msg.get_srcSystem() != self.target[0]:
            return
        if self.from_vehicle(msg):
            self.last[kind] = msg
        elif kind == "NAMED_VALUE_FLOAT" and self.from_simulator(msg):  # its pacing: rtf (live), rtf_run
            self.last[f"{kind}:{msg.name}"] = msg
        if kind == "MISSION_ITEM_REACHED" and self.from_vehicle(msg):
            self.reached.append(msg.seq)
        elif kind == "STATUSTEXT" and self.from_vehicle(msg):
            text = self._assembler.add(msg)
            if text is not None:
                self.texts.append(text)
                self.texts_received += 1

    def _note_clock(self, msg) -> None:
        # a forged clock would end waits early or stretch them (t = 4e12 s once, through the UDP bridge)
        if not self.from_simulator(msg):
            self._ignored_clock += 1
            return
        stamp = msg.time_unix_usec
        if 0 < stamp < 1 << 62:
            self.sim_us = stamp if self.sim_us is None else max(self.sim_us, stamp)
        self.last["SYSTEM_TIME"] = msg

    def new_texts(self, seen: int) -> list[str]:
        """The texts received after the first ``seen`` (as many of them as ``texts`` still holds)."""
        new = min(self.texts_received - seen, len(self.texts))
        return list(self.texts)[len(self.texts) - new :] if new > 0 else []

    def pump(self) -> list:
        """Take in what has arrived; the messages, the autopilot's replies in the order it sent them (over
        UDP everything is: one socket), then on the bus the telemetry and the clock."""
        if self.gcs_heartbeat and time.monotonic() - self._beat_at >= 1.0:
            self._beat_at = time.monotonic()
            self.send(self.mav.heartbeat_encode(MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE))
        msgs = self.transport.poll()
        for msg in msgs:
            self._note(msg)
        self._trimmer.maybe()  # at most every 30 wall s (transport.memory): a busy link never leaves a poll empty
        return msgs

    def send(self, msg) -> None:
        self.transport.send(msg)

    def time(self) -> float | None:
        """Simulated seconds (None until the vehicle's clock has been heard)."""
        return None if self.sim_us is None else self.sim_us * 1e-6

    def next_seq(self) -> int:
        self._seq = (self._seq + 1) & 0xFFFF
        return self._seq

    # -- waiting ----------------------------------------------------------------------------
    def _deadline(self, timeout_sim: float):
        # the start is the first clock reading after the first poll: a vehicle not polled for a while
        # catches up on its clock there, which is no time spent waiting
        start_sim, start_wall = None, time.monotonic()
        wall_limit = self.wall_factor * timeout_sim + self.wall_grace

        def expired(what: str) -> None:
            nonlocal start_sim
            now = self.time()
            if start_sim is None:
                start_sim = now
            sim = 0.0 if now is None or start_sim is None else now - start_sim
            wall = time.monotonic() - start_wall
            if sim >= timeout_sim or wall >= wall_limit:
                clock = "" if now is not None else ", no simulated clock heard"
                raise TimedOut(f"{what}: timed out after {sim:.1f} s of simulated time ({wall:.1f} s wall{clock})")

        return expired

    def wait_for(self, match, what: str, timeout_sim: float = 10.0, resend=None):
        """The first message for which ``match(msg)`` is true. ``resend``: called every
        ``RESEND_S`` wall seconds without it, at most ``MAX_RESENDS`` times (protocol retries)."""
        expired = self._deadline(timeout_sim)
        sent_at, resends = time.monotonic(), 0
        while True:
            for msg in self.pump():
                if match(msg):
                    return msg
            expired(what)
            if resend is not None and resends < MAX_RESENDS and time.monotonic() - sent_at >= RESEND_S:
                resend()
                sent_at, resends = time.monotonic(), resends + 1
            time.sleep(0.002)

    def wait_until(self, predicate, timeout_sim: float = 30.0, what: str | None = None):
        """Wait until ``predicate(vehicle)`` is truthy; returns its value."""
        expired = self._deadline(timeout_sim)
        while True:
            self.pump()
            value = predicate(self)
            if value:
                return value
            expired(what or getattr(predicate, "__name__", "condition"))
            time.sleep(0.005)

    def sleep(self, seconds_sim: float) -> None:
        """Let ``seconds_sim`` of simulated time pass."""
        self.wait_until(lambda v: v.time() is not None, timeout_sim=10.0, what="simulated clock")
        until = self.time() + seconds_sim
        self.wait_until(lambda v: v.time() >= until, timeout_sim=seconds_sim + 1.0, what="sleep")

    def wait_heartbeat(self, timeout_sim: float = 30.0):
        return self.wait_for(lambda m: m.get_type() == "HEARTBEAT" and self.from_vehicle(m), "HEARTBEAT",
                             timeout_sim)  # fmt: skip

    def command(self, command: int, *params: float, what: str | None = None, timeout_sim: float = 10.0) -> None:
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        msg = self.mav.command_long_encode(*self.target, command, 0, *p)
        self.send(msg)
        ack = self.wait_for(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command and self.for_me(m),
                            what or f"command {command}", timeout_sim)  # fmt: skip
        if ack.result != MAV_RESULT_ACCEPTED:
            raise Refused(what or f"command {command}", ack.result, MAV_RESULT_NAMES.get(ack.result, "?"))
