"""Telemetry paced in simulated time, and the flat-earth geodesy it reports positions with.

HEARTBEAT, SYS_STATUS, EXTENDED_SYS_STATE, HOME_POSITION, GPS_GLOBAL_ORIGIN, MISSION_CURRENT and
HELI_LINK_STATS at 1 Hz; ATTITUDE and LOCAL_POSITION_NED at 20 Hz; GLOBAL_POSITION_INT at 10 Hz
(a flat-earth offset from a fixed origin); VFR_HUD at 4 Hz. Sans-IO: :meth:`Telemetry.tick` takes
the simulated time and the vehicle's state and returns the replies that are due.

A state that is not finite (a NaN or inf from the wire or the estimator) never stops telemetry:
ATTITUDE and LOCAL_POSITION_NED carry the floats as they are (NaN says "unknown"), the messages
with integer fields (GLOBAL_POSITION_INT, VFR_HUD) are withheld, and :attr:`Telemetry.reports`
gets one status when that starts and one when it ends (issue 12: ``round(nan)`` killed the process).
"""

from __future__ import annotations

import math

from helisitl.protocol.constants import (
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
TELEMETRY_US = {"slow": 1_000_000, "attitude": 50_000, "local": 50_000, "global": 100_000, "hud": 250_000}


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


class Telemetry:
    def __init__(self, origin=DEFAULT_ORIGIN):
        self.origin = origin
        self.next_us = dict.fromkeys(TELEMETRY_US, 0)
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

    def request_home(self) -> None:
        """MAV_CMD_GET_HOME_POSITION and friends: the 1 Hz group goes out at the next state."""
        self.next_us["slow"] = 0

    def tick(self, t_us: int, m, controls, *, mode: int, armed: bool, state_lost: bool, active: bool,
             mission_current, link, ctrl_fault: bool = False) -> list[Reply]:  # fmt: skip
        """The telemetry due at ``t_us`` for state ``m`` (12, NED) and normalised ``controls``;
        ``mission_current()`` gives the MISSION_CURRENT reply, ``link`` the receive counters."""
        due = [k for k, v in self.next_us.items() if t_us >= v]
        out = []
        finite = self._check_state(t_us, m) if due else self.state_finite
        ms = (t_us // 1000) & 0xFFFFFFFF
        for kind in due:
            self.next_us[kind] = t_us + TELEMETRY_US[kind]
            if kind == "slow":
                landed = MAV_LANDED_STATE_IN_AIR if active else MAV_LANDED_STATE_ON_GROUND
                lat0, lon0, alt0 = (int(round(self.origin[0] * 1e7)), int(round(self.origin[1] * 1e7)),
                                    int(round(self.origin[2] * 1000)))  # fmt: skip
                out += [heartbeat(mode, armed, state_lost, ctrl_fault),
                        reply("SYS_STATUS", 0, 0, 0, 0, 0, -1, -1, 0, 0, 0, 0, 0, 0),
                        reply("EXTENDED_SYS_STATE", MAV_VTOL_STATE_UNDEFINED, landed),
                        reply("HOME_POSITION", lat0, lon0, alt0, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0, t_us),
                        reply("GPS_GLOBAL_ORIGIN", lat0, lon0, alt0, t_us),
                        mission_current(),
                        reply("HELI_LINK_STATS", t_us, link.frames_ok, link.bad_crc, link.bad_length,
                              link.bad_signature, link.unknown_id, 0, 0)]  # fmt: skip
            elif kind == "attitude":
                out.append(reply("ATTITUDE", ms, m[6], m[7], m[8], m[9], m[10], m[11]))
            elif kind == "local":
                out.append(reply("LOCAL_POSITION_NED", ms, m[0], m[1], m[2], m[3], m[4], m[5]))
            elif not finite:
                continue  # global, hud: integer fields a NaN cannot go into
            elif kind == "global":
                lat, lon, alt = global_position(self.origin, m)
                hdg = int(round(heading_deg(m[8]) * 100)) % 36000
                relative = int(round(max(-2e6, min(2e6, -m[2])) * 1000))
                vx, vy, vz = (int16(float(v) * 100) for v in m[3:6])  # Python floats: overflow is inf, silently
                out.append(reply("GLOBAL_POSITION_INT", ms, lat, lon, alt, relative, vx, vy, vz, hdg))
            elif kind == "hud":
                speed = math.hypot(m[3], m[4])
                throttle = int(max(0.0, min(100.0, 100 * controls[0])))
                out.append(reply("VFR_HUD", speed, speed, int(heading_deg(m[8])), throttle, -m[2], -m[5]))
        return out
