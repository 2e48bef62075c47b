"""Telemetry paced in simulated time, and the flat-earth geodesy it reports positions with.

HEARTBEAT, SYS_STATUS, EXTENDED_SYS_STATE, HOME_POSITION, GPS_GLOBAL_ORIGIN, MISSION_CURRENT and
HELI_LINK_STATS at 1 Hz; ATTITUDE and LOCAL_POSITION_NED at 20 Hz; GLOBAL_POSITION_INT at 10 Hz
(a flat-earth offset from a fixed origin); VFR_HUD at 4 Hz. Sans-IO: :meth:`Telemetry.tick` takes
the simulated time and the vehicle's state and returns the replies that are due.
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
)

from .events import Reply, reply

EARTH_RADIUS = 6_378_137.0
DEFAULT_ORIGIN = (47.397742, 8.545594, 488.0)  # lat, lon (deg), alt (m AMSL): any fixed point works
TELEMETRY_US = {"slow": 1_000_000, "attitude": 50_000, "local": 50_000, "global": 100_000, "hud": 250_000}


def int16(value: float) -> int:
    """Telemetry fields in cm/s are int16: clamp rather than crash on a vehicle out of range."""
    return int(max(-32767, min(32767, round(value))))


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

    def request_home(self) -> None:
        """MAV_CMD_GET_HOME_POSITION and friends: the 1 Hz group goes out at the next state."""
        self.next_us["slow"] = 0

    def tick(self, t_us: int, m, controls, *, mode: int, armed: bool, state_lost: bool, active: bool,
             mission_current, link, ctrl_fault: bool = False) -> list[Reply]:  # fmt: skip
        """The telemetry due at ``t_us`` for state ``m`` (12, NED) and normalised ``controls``;
        ``mission_current()`` gives the MISSION_CURRENT reply, ``link`` the receive counters."""
        due = [k for k, v in self.next_us.items() if t_us >= v]
        out = []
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
            elif kind == "global":
                lat, lon, alt = global_position(self.origin, m)
                hdg = int(round(math.degrees(m[8]) % 360 * 100))
                relative = int(round(max(-2e6, min(2e6, -m[2])) * 1000))
                out.append(reply("GLOBAL_POSITION_INT", ms, lat, lon, alt, relative, int16(m[3] * 100),
                                 int16(m[4] * 100), int16(m[5] * 100), hdg))  # fmt: skip
            elif kind == "hud":
                speed = math.hypot(m[3], m[4])
                throttle = int(max(0.0, min(100.0, 100 * controls[0])))
                out.append(reply("VFR_HUD", speed, speed, int(math.degrees(m[8]) % 360), throttle, -m[2], -m[5]))
        return out
