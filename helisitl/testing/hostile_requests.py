"""Hostile MAVLink frames, the ground-station part: well-formed frames with valid contents, as any client may
send them (kind ``request``, :func:`requests`), from random system ids and from 255. The vehicle must answer
them by the protocol, and no such frame from a stranger may end a flight.
"""

from __future__ import annotations

import math
import random

from helisitl.protocol import dialect
from helisitl.protocol.constants import (
    ARM_FORCE_MAGIC,
    CMD_ARM_DISARM,
    CMD_DO_SET_MISSION_CURRENT,
    CMD_DO_SET_MODE,
    CMD_MISSION_START,
    CMD_REQUEST_CAPABILITIES,
    CMD_REQUEST_MESSAGE,
    FRAME_GLOBAL_INT,
    FRAME_LOCAL_NED,
    MAV_AUTOPILOT_INVALID,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    MAV_PARAM_TYPE_REAL32,
    MAV_TYPE_GCS,
    MISSION_ACCEPTED,
    MISSION_TYPE_MISSION,
    MODE_NAMES,
    NAV_WAYPOINT,
)
from helisitl.protocol.frames import FrameEncoder

from .hostile_contents import PARAMS, UNIX_TIME_US, VEHICLE_SYSID, HostileFrame, layout_of, packed_values, target_ids

_mod = dialect.load()
_NAN = math.nan
# -- a ground station's well-formed traffic ------------------------------------------------------------
FORCE_DISARM = ARM_FORCE_MAGIC  # COMMAND_LONG ARM_DISARM param2 that forces a disarm in flight: never sent
UNKNOWN_COMMANDS = ("MAV_CMD_NAV_TAKEOFF", "MAV_CMD_NAV_RETURN_TO_LAUNCH", "MAV_CMD_DO_REPOSITION",
                    "MAV_CMD_PREFLIGHT_CALIBRATION", "MAV_CMD_DO_MOTOR_TEST")  # fmt: skip
REQUESTED_MESSAGES = ("AUTOPILOT_VERSION", "HOME_POSITION", "GPS_GLOBAL_ORIGIN", "SYS_STATUS", "ATTITUDE",
                      "EXTENDED_SYS_STATE", "GLOBAL_POSITION_INT")  # fmt: skip


def _unused(rng) -> float:
    """A parameter the command does not use: 0 or NaN (MAVLink's "not used", as MAVSDK sends it)."""
    return _NAN if rng.random() < 0.5 else 0.0


def _request_command(rng) -> tuple[int, list[float], str]:
    p = [_unused(rng) for _ in range(7)]
    way = rng.randrange(10)
    if way == 0:
        cmd, p[0], what = CMD_ARM_DISARM, 0.0, "disarm"
        p[1] = rng.choice((0.0, _NAN, float(rng.randrange(1, FORCE_DISARM))))
    elif way == 1:
        cmd, p[0], what = CMD_ARM_DISARM, 1.0, "arm"
    elif way in (2, 3):
        mode = rng.choice(sorted(MODE_NAMES))
        cmd, p[0], p[1], what = CMD_DO_SET_MODE, float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(mode), "mode"
        what = f"mode {MODE_NAMES[mode]}"
    elif way == 4:
        cmd, p[0], p[1], what = CMD_MISSION_START, 0.0, 0.0, "mission start"
    elif way == 5:
        cmd, p[0], what = CMD_DO_SET_MISSION_CURRENT, float(rng.randrange(6)), "set current"
    elif way == 6:
        name = rng.choice(REQUESTED_MESSAGES)
        cmd, p[0], what = CMD_REQUEST_MESSAGE, float(getattr(_mod, f"MAVLINK_MSG_ID_{name}")), f"request {name}"
    elif way == 7:
        name = rng.choice(REQUESTED_MESSAGES)
        interval = rng.choice((-1.0, 0.0, 100_000.0, 1_000_000.0))
        cmd, what = _mod.MAV_CMD_SET_MESSAGE_INTERVAL, f"interval {name} {interval:g}"
        p[0], p[1] = float(getattr(_mod, f"MAVLINK_MSG_ID_{name}")), interval
    elif way == 8:
        cmd, p[0], what = CMD_REQUEST_CAPABILITIES, 1.0, "capabilities"
    else:
        name = rng.choice(UNKNOWN_COMMANDS)
        cmd, what = getattr(_mod, name), name
    return cmd, p, what


def _request_command_long(rng):
    cmd, p, what = _request_command(rng)
    fields = {f"param{i + 1}": v for i, v in enumerate(p)}
    return {**fields, "command": cmd, "confirmation": rng.randrange(3), **target_ids(rng)}, what


def _request_command_int(rng):
    cmd, p, what = _request_command(rng)
    fields = {f"param{i + 1}": v for i, v in enumerate(p[:4])}
    fields.update({"x": 0, "y": 0, "z": p[6], "frame": FRAME_GLOBAL_INT})
    return {**fields, "command": cmd, **target_ids(rng)}, what


def _request_set_mode(rng):
    mode = rng.choice(sorted(MODE_NAMES))
    return {"custom_mode": mode, "base_mode": MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            "target_system": VEHICLE_SYSID}, f"mode {MODE_NAMES[mode]}"  # fmt: skip


def _request_mission(rng):
    kind = rng.choice(("MISSION_REQUEST_LIST", "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_REQUEST_INT",
                       "MISSION_ACK", "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT"))  # fmt: skip
    fields = {"mission_type": MISSION_TYPE_MISSION, **target_ids(rng)}
    if kind == "MISSION_COUNT":
        fields["count"] = rng.randrange(1, 6)
    elif kind == "MISSION_ITEM_INT":  # a point 1 m around the hover's, in the spec's local scale
        fields.update({"seq": rng.randrange(5), "frame": FRAME_LOCAL_NED, "command": NAV_WAYPOINT, "autocontinue": 1,
                       "param1": 0.0, "param2": 0.5, "param4": _NAN, "x": rng.randrange(-10_000, 10_001),
                       "y": rng.randrange(-10_000, 10_001), "z": -10.0})  # fmt: skip
    elif kind in ("MISSION_REQUEST_INT", "MISSION_SET_CURRENT"):
        fields["seq"] = rng.randrange(5)
    elif kind == "MISSION_ACK":
        fields["type"] = rng.choice((MISSION_ACCEPTED, _mod.MAV_MISSION_OPERATION_CANCELLED))
    return kind, fields, kind


def _request_param(rng):
    names, _settable = PARAMS
    way = rng.randrange(20)
    if way == 0:  # a whole dump each: rare
        return "PARAM_REQUEST_LIST", target_ids(rng), "list"
    name = rng.choice(names)
    if way < 12:
        index = rng.randrange(len(names)) if rng.random() < 0.3 else -1
        fields = {"param_id": b"" if index >= 0 else name.encode(), "param_index": index, **target_ids(rng)}
        return "PARAM_REQUEST_READ", fields, f"read {name if index < 0 else index}"
    value = _DEFAULT_VALUES.get(name, 0.0)  # its value in the shipped gains: a set that changes nothing
    return "PARAM_SET", {"param_id": name.encode(), "param_value": value, "param_type": MAV_PARAM_TYPE_REAL32,
                         **target_ids(rng)}, f"set {name}={value:g}"  # fmt: skip


def _request_clock(rng):
    way = rng.randrange(3)
    if way == 0:
        unix = rng.choice(((1 << 64) - 1, 1 << 62, UNIX_TIME_US, 0, rng.randrange(1 << 64)))
        return "SYSTEM_TIME", {"time_unix_usec": unix, "time_boot_ms": rng.randrange(1 << 32)}, f"forged {unix}"
    if way == 1:
        return "TIMESYNC", {"tc1": 0, "ts1": rng.randrange(1 << 63)}, "timesync"
    return "HEARTBEAT", {"type": MAV_TYPE_GCS, "autopilot": MAV_AUTOPILOT_INVALID, "mavlink_version": 3}, "gcs beat"


def _default_values() -> dict[str, float]:
    try:
        from autopilot.laws.gain_parameters import value
        from helisitl.run import scenario
    except ImportError:  # pragma: no cover - the generator without the autopilot package
        return {}
    gains = scenario.load("hover").gains
    return {name: value(gains, name) for name in PARAMS[0]}


_DEFAULT_VALUES = _default_values()
REQUEST_SOURCES = (*((s, 190) for s in range(2, 255)), (255, 190), (255, 0))  # strangers and the 255 convention


def requests(n: int, seed: int = 0) -> list[HostileFrame]:
    """``n`` well-formed frames with valid contents, as ground stations send them (module doc), from random
    system ids (never the vehicle's) and from 255; seeded."""
    rng = random.Random(seed)
    encoders: dict[tuple, FrameEncoder] = {}  # one per source: its frames numbered in one sequence
    packers: dict[tuple, object] = {}
    out = []
    for _ in range(n):
        src = rng.choice(REQUEST_SOURCES) if rng.random() < 0.7 else (255, 190)
        way = rng.random()
        if way < 0.4:
            name, (fields, what) = "COMMAND_LONG", _request_command_long(rng)
        elif way < 0.5:
            name, (fields, what) = "COMMAND_INT", _request_command_int(rng)
        elif way < 0.55:
            name, (fields, what) = "SET_MODE", _request_set_mode(rng)
        elif way < 0.75:
            name, fields, what = _request_mission(rng)
        elif way < 0.9:
            name, fields, what = _request_param(rng)
        else:
            name, fields, what = _request_clock(rng)
        packer = packers.get((src, name))
        if packer is None:
            encoder = encoders.get(src) or encoders.setdefault(src, FrameEncoder(*src))
            packer = packers[(src, name)] = encoder.packer(name)
        frame = packer.pack(packed_values(layout_of(name), fields))
        out.append(HostileFrame("request", name, frame, src, src, f"{name} {what}"))
    return out
