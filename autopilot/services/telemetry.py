"""Telemetry paced in simulated time, and the flat-earth geodesy it reports positions with.

Each streamed message has its own interval (:data:`STREAM_US`): HEARTBEAT, SYS_STATUS,
EXTENDED_SYS_STATE, HOME_POSITION, GPS_GLOBAL_ORIGIN, MISSION_CURRENT and HELI_LINK_STATS at 1 Hz;
ATTITUDE and LOCAL_POSITION_NED at 20 Hz; GLOBAL_POSITION_INT at 10 Hz (a flat-earth offset from a
fixed origin); VFR_HUD at 4 Hz. MAV_CMD_SET_MESSAGE_INTERVAL changes one (:meth:`Telemetry.set_interval`:
0 the default, -1 off, a positive interval in us, never faster than one per state, since the states pace
telemetry; HEARTBEAT can be neither switched off nor slowed below 1 Hz) and MESSAGE_INTERVAL reports it;
MAV_CMD_REQUEST_MESSAGE asks for one now (:meth:`Telemetry.message`, or :meth:`Telemetry.request` for the
next state). Sans-IO: :meth:`Telemetry.tick` takes the simulated time and the vehicle's state and returns
the replies that are due.

A state that is not finite (a NaN or inf from the wire or the estimator) never stops telemetry:
ATTITUDE and LOCAL_POSITION_NED carry the floats as they are (NaN says "unknown"), the messages
with integer fields (GLOBAL_POSITION_INT, VFR_HUD) are withheld, and :attr:`Telemetry.reports`
gets one status when that starts and one when it ends (``round(nan)`` would kill the process).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from helisitl.protocol.constants import (
    ATTITUDE_PERIOD_US,
    MAV_AUTOPILOT_GENERIC,
    MAV_LANDED_STATE_IN_AIR,
    MAV_LANDED_STATE_ON_GROUND,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    MAV_MODE_FLAG_SAFETY_ARMED,
    MAV_STATE_ACTIVE,
    MAV_STATE_CRITICAL,
    MAV_STATE_STANDBY,
    MAV_TYPE_HELICOPTER,
    MAV_VTOL_STATE_UNDEFINED,
    SEVERITY_CRITICAL,
    SEVERITY_INFO,
)

from .events import Reply, Status, reply

EARTH_RADIUS = 6_378_137.0
DEFAULT_ORIGIN = (47.397742, 8.545594, 488.0)  # lat, lon (deg), alt (m AMSL): any fixed point works


def int16(value: float) -> int:
    """Telemetry fields in cm/s are int16: clamp rather than crash on a vehicle out of range
    (a finite speed times 100 may overflow to inf; NaN, which callers withhold, reads as 0)."""
    if math.isnan(value):
        return 0
    return int(round(max(-32767.0, min(32767.0, value))))


def heading_deg(psi: float) -> float:
    """A finite yaw (rad) as a heading in [0, 360) deg (reduced first: degrees(1e308) is inf)."""
    return math.degrees(math.fmod(psi, math.tau)) % 360.0


def global_position(origin, m) -> tuple[int, int, int]:
    """(lat, lon in degE7, alt in mm AMSL) of the NED state ``m`` relative to ``origin``."""
    lat0, lon0, alt0 = origin
    lat = max(-90.0, min(90.0, lat0 + math.degrees(m[0] / EARTH_RADIUS)))
    lon = (lon0 + math.degrees(m[1] / (EARTH_RADIUS * math.cos(math.radians(lat0)))) + 180.0) % 360.0 - 180.0
    alt = max(-2e6, min(2e6, alt0 - m[2]))  # int32 mm
    return int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000))


def heartbeat(mode: int, armed: bool, state_lost: bool, ctrl_fault: bool = False) -> Reply:
    """HEARTBEAT: MAV_STATE_CRITICAL while a failsafe (state lost, controller fault) is in force."""
    base = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    state = MAV_STATE_CRITICAL if state_lost or ctrl_fault else (MAV_STATE_ACTIVE if armed else MAV_STATE_STANDBY)
    return reply("HEARTBEAT", MAV_TYPE_HELICOPTER, MAV_AUTOPILOT_GENERIC, base, mode, state)


# each streamed message and its default interval (us); the 1 Hz group goes out in this order
STREAM_US = {"HEARTBEAT": 1_000_000, "SYS_STATUS": 1_000_000, "EXTENDED_SYS_STATE": 1_000_000,
             "HOME_POSITION": 1_000_000, "GPS_GLOBAL_ORIGIN": 1_000_000, "MISSION_CURRENT": 1_000_000,
             "HELI_LINK_STATS": 1_000_000, "ATTITUDE": ATTITUDE_PERIOD_US, "LOCAL_POSITION_NED": 50_000,
             "GLOBAL_POSITION_INT": 100_000, "VFR_HUD": 250_000}  # fmt: skip
STATE_MESSAGES = ("ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "VFR_HUD")  # they need a state
INTEGER_MESSAGES = ("GLOBAL_POSITION_INT", "VFR_HUD")  # integer fields a NaN cannot go into
INTERVAL_DEFAULT, INTERVAL_OFF = 0, -1  # MAV_CMD_SET_MESSAGE_INTERVAL param2 (common.xml)
INTERVAL_MAX_US = 2**31 - 1  # MESSAGE_INTERVAL.interval_us is an int32
# ground stations take a vehicle without HEARTBEAT for lost: never off, and at least 1 Hz
SLOWEST_US = {"HEARTBEAT": 1_000_000}


@dataclass(frozen=True)
class VehicleView:
    """What telemetry reports besides the state: the modes, failsafes and link counters."""

    mode: int
    armed: bool
    state_lost: bool
    active: bool
    mission_current: object  # () -> the MISSION_CURRENT reply
    link: object  # the receive counters (frames_ok, bad_crc, ...)
    ctrl_fault: bool = False


class Telemetry:
    def __init__(self, origin=DEFAULT_ORIGIN, min_interval_us: int = 0):
        self.origin = origin
        self.min_interval_us = min_interval_us  # the state period: telemetry goes out at most once per state
        self.interval_us = dict(STREAM_US)  # in force: > 0, or INTERVAL_OFF
        self.next_us = dict.fromkeys(STREAM_US, 0)
        self.pending: list[str] = []  # asked for with MAV_CMD_REQUEST_MESSAGE: sent with the next state
        self.next_due_us = 0  # no stream is due before this stamp (nothing pending): the per-state check is one compare
        self.state_finite = True
        self.reports: list[Status] = []  # what the process sends as STATUSTEXT (take_reports)

    def take_reports(self) -> list[Status]:
        out, self.reports = self.reports, []
        return out

    def _check_state(self, t_us: int, m) -> bool:
        """Whether the state is finite; a status when that changes."""
        finite = all(math.isfinite(v) for v in m[:12])
        if finite != self.state_finite:
            self.state_finite = finite
            text = (f"state finite again at t={t_us / 1e6:.2f} s" if finite else
                    f"state not finite at t={t_us / 1e6:.2f} s: position telemetry withheld")  # fmt: skip
            self.reports.append(Status(text, SEVERITY_INFO if finite else SEVERITY_CRITICAL))
        return finite

    # -- MAV_CMD_SET_MESSAGE_INTERVAL / GET_MESSAGE_INTERVAL / REQUEST_MESSAGE ---------------------------
    def set_interval(self, name: str, interval_us: int) -> str | None:
        """Set the interval of stream ``name``; why not, or None when done (changes nothing if refused)."""
        if name not in STREAM_US:
            return f"{name} is not streamed"
        if interval_us == INTERVAL_DEFAULT:
            interval_us = STREAM_US[name]
        elif interval_us == INTERVAL_OFF:
            if name in SLOWEST_US:
                return f"{name} cannot be switched off"
        elif interval_us < 0 or interval_us > INTERVAL_MAX_US:
            return f"interval {interval_us} us: -1 (off), 0 (default) or 1..{INTERVAL_MAX_US} us"
        elif interval_us < self.min_interval_us:
            return f"interval {interval_us} us is shorter than the state period {self.min_interval_us} us"
        elif interval_us > SLOWEST_US.get(name, INTERVAL_MAX_US):
            return f"{name} goes out at least every {SLOWEST_US[name]} us"
        self.interval_us[name] = interval_us
        self.next_us[name] = self.next_due_us = 0  # the new pace starts at the next state
        return None

    def interval(self, name: str) -> int:
        """MESSAGE_INTERVAL.interval_us of ``name``: the interval, -1 when switched off, 0 when not streamed."""
        return self.interval_us.get(name, 0)

    def request(self, name: str) -> None:
        """Send ``name`` (a stream) with the next state, whatever its interval."""
        if name in STREAM_US and name not in self.pending:
            self.pending.append(name)
            self.next_due_us = 0

    def request_home(self) -> None:
        """MAV_CMD_GET_HOME_POSITION: HOME_POSITION at the next state."""
        self.request("HOME_POSITION")

    def due(self, t_us: int) -> bool:
        """Whether anything may be due at ``t_us`` (False: :meth:`tick` would return nothing). The streams go at
        most at 50 Hz of simulated time, the states at the control rate: most states need nothing but this."""
        return t_us >= self.next_due_us

    def tick(self, t_us: int, m, controls, *, mode: int, armed: bool, state_lost: bool, active: bool,
             mission_current, link, ctrl_fault: bool = False) -> list[Reply]:  # fmt: skip
        """The telemetry due at ``t_us`` for state ``m`` (12, NED) and normalised ``controls``;
        ``mission_current()`` gives the MISSION_CURRENT reply, ``link`` the receive counters."""
        if t_us < self.next_due_us:
            return []
        due = [k for k, v in self.next_us.items() if t_us >= v and self.interval_us[k] > 0]
        due += [k for k in self.pending if k not in due]
        self.pending = []
        if not due:
            self._next_due()
            return []
        view = VehicleView(mode, armed, state_lost, active, mission_current, link, ctrl_fault)
        finite = self._check_state(t_us, m)
        out = []
        for name in due:
            interval = self.interval_us[name]
            if interval > 0:  # keep the phase (states need not divide the interval), but never catch up a burst
                nxt = self.next_us[name] + interval
                self.next_us[name] = nxt if nxt > t_us else t_us + interval
            if finite or name not in INTEGER_MESSAGES:
                out.append(self.message(name, t_us, m, controls, view))
        self._next_due()
        return out

    def _next_due(self) -> None:
        live = [v for k, v in self.next_us.items() if self.interval_us[k] > 0]
        self.next_due_us = min(live) if live and not self.pending else 0

    def message(self, name: str, t_us: int, m, controls, v: VehicleView) -> Reply:
        """Stream ``name`` for state ``m`` at ``t_us`` (the state messages need a finite state for the
        integer ones: the caller checks)."""
        if name == "HEARTBEAT":
            return heartbeat(v.mode, v.armed, v.state_lost, v.ctrl_fault)
        if name == "SYS_STATUS":
            return reply("SYS_STATUS", 0, 0, 0, 0, 0, -1, -1, 0, 0, 0, 0, 0, 0)
        if name == "EXTENDED_SYS_STATE":
            landed = MAV_LANDED_STATE_IN_AIR if v.active else MAV_LANDED_STATE_ON_GROUND
            return reply("EXTENDED_SYS_STATE", MAV_VTOL_STATE_UNDEFINED, landed)
        if name in ("HOME_POSITION", "GPS_GLOBAL_ORIGIN"):
            lat0, lon0, alt0 = (int(round(self.origin[0] * 1e7)), int(round(self.origin[1] * 1e7)),
                                int(round(self.origin[2] * 1000)))  # fmt: skip
            if name == "HOME_POSITION":
                return reply("HOME_POSITION", lat0, lon0, alt0, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0, t_us)
            return reply("GPS_GLOBAL_ORIGIN", lat0, lon0, alt0, t_us)
        if name == "MISSION_CURRENT":
            return v.mission_current()
        if name == "HELI_LINK_STATS":
            link = v.link
            return reply("HELI_LINK_STATS", t_us, link.frames_ok, link.bad_crc, link.bad_length, link.bad_signature,
                         link.unknown_id, 0, 0)  # fmt: skip
        ms = (t_us // 1000) & 0xFFFFFFFF
        if name == "ATTITUDE":
            return reply("ATTITUDE", ms, m[6], m[7], m[8], m[9], m[10], m[11])
        if name == "LOCAL_POSITION_NED":
            return reply("LOCAL_POSITION_NED", ms, m[0], m[1], m[2], m[3], m[4], m[5])
        if name == "GLOBAL_POSITION_INT":
            lat, lon, alt = global_position(self.origin, m)
            hdg = int(round(heading_deg(m[8]) * 100)) % 36000
            relative = int(round(max(-2e6, min(2e6, -m[2])) * 1000))
            vx, vy, vz = (int16(float(x) * 100) for x in m[3:6])  # Python floats: overflow is inf, silently
            return reply("GLOBAL_POSITION_INT", ms, lat, lon, alt, relative, vx, vy, vz, hdg)
        if name == "VFR_HUD":
            speed = math.hypot(m[3], m[4])
            throttle = int(max(0.0, min(100.0, 100 * controls[0])))
            return reply("VFR_HUD", speed, speed, int(heading_deg(m[8])), throttle, -m[2], -m[5])
        raise ValueError(f"{name} is not streamed")


class Streams:
    """The telemetry's side of the commands (:class:`autopilot.services.commands.CommandService`): a message
    now, a stream's interval. ``snapshot()`` gives the vehicle now: (simulated time in us, state, normalised
    controls, :class:`VehicleView`)."""

    def __init__(self, telemetry: Telemetry, snapshot):
        self.telemetry, self._snapshot = telemetry, snapshot

    def message_now(self, name: str) -> list[Reply] | None:
        """MAV_CMD_REQUEST_MESSAGE of a stream: the message now, or with the first state when it needs one
        (an empty list); None when ``name`` is no stream."""
        if name not in STREAM_US:
            return None
        if name in STATE_MESSAGES:  # from the state of the next frame, which is when it is seen
            self.telemetry.request(name)
            return []
        return [self.telemetry.message(name, *self._snapshot())]

    def set_message_interval(self, name: str, interval_us: int) -> str | None:
        return self.telemetry.set_interval(name, interval_us)

    def message_interval(self, name: str) -> int:
        return self.telemetry.interval(name)
