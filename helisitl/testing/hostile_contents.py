"""Hostile MAVLink frames, the contents part: well-formed frames of the messages the stack handles, with NaN,
inf or huge values in the fields that matter, out-of-range enums, ids or counts (kind ``bad_content``), and
the frame record every hostile frame is (:class:`HostileFrame`). :mod:`.hostile` draws from these.
"""

from __future__ import annotations

import dataclasses
import math
import re

from helisitl.protocol import dialect
from helisitl.protocol.constants import (
    AUTOPILOT_COMPID,
    CMD_ARM_DISARM,
    CMD_DO_SET_MISSION_CURRENT,
    CMD_DO_SET_MODE,
    CMD_MISSION_START,
    CMD_REQUEST_MESSAGE,
    HIL_LOCKSTEP_FLAG,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    MAV_MODE_FLAG_SAFETY_ARMED,
    MAV_TYPE_GCS,
    MISSION_TYPE_ALL,
    MISSION_TYPE_MISSION,
    MISSION_TYPE_RALLY,
    MODE_NAMES,
    SIM_COMPID,
    TRAJECTORY_AXES,
)

KINDS = ("random", "bitflip", "truncated", "oversized", "bad_flags", "unknown_id", "bad_content")
BROKEN_KINDS = KINDS[:-1]

VEHICLE_SYSID = 1
VEHICLE_IDS = ((VEHICLE_SYSID, AUTOPILOT_COMPID), (VEHICLE_SYSID, SIM_COMPID))  # spoofed sources
FOREIGN_IDS = ((255, 230), (254, 1), (7, 1), (0, 0), (250, 250), (255, 1))  # strangers (not the run's GCS)
FOREIGN_KEYS = ((254, 1), (7, 1), (0, 0), (250, 250), (255, 1))  # bus keys a stranger publishes under

_mod = dialect.load()
_NAN, _INF = math.nan, math.inf
BAD_FLOATS = (_NAN, _INF, -_INF, 3.4e38, -3.4e38, 1e30, -1e30)
BAD_DOUBLES = (_NAN, _INF, -_INF, 1e308, -1e308, 1e300, -1e300)
UNIX_TIME_US = 1_766_000_000_000_000  # a Unix time in us (December 2025), as MAVProxy's system_time sends
CONTROL_PERIOD_US = 4000  # the shipped scenarios' 250 Hz: HIL_ACTUATOR_CONTROLS stamps that could match a frame


@dataclasses.dataclass(frozen=True, slots=True)
class HostileFrame:
    kind: str
    name: str  # the message it claims to be (the bus key's last chunk)
    frame: bytes
    src: tuple[int, int]  # the ids in its header
    key: tuple[int, int]  # the ids of the bus key to publish it under
    what: str  # what is wrong with it, e.g. "COMMAND_LONG 400 param1=nan"

    @property
    def broken(self) -> bool:
        """True when the receive path must drop it (as opposed to a handler refusing or answering it)."""
        return self.kind in BROKEN_KINDS

    @property
    def spoofed(self) -> bool:
        return self.src in VEHICLE_IDS


# -- well-formed frames with bad contents -------------------------------------------------------------
def _layout(name: str):
    cls = getattr(_mod, f"MAVLink_{name.lower()}_message")
    codes = [(int(n) if n else 1, c) for n, c in (_split(t) for t in _tokens(cls.unpacker.format))]
    fields = []
    for fname, (count, code) in zip(cls.ordered_fieldnames, codes, strict=True):
        fields.append((fname, 1 if code == "s" else count, code))
    return fields


def _tokens(fmt: str) -> list[str]:
    return re.findall(r"\d*[a-zA-Z?]", fmt.lstrip("<"))


def _split(token: str) -> tuple[str, str]:
    return token[:-1], token[-1]


def packed_values(layout, fields: dict) -> tuple:
    """Wire-order values of a message from ``fields`` (missing ones zero)."""
    out = []
    for fname, count, code in layout:
        v = fields.get(fname)
        zero = b"" if code == "s" else 0.0 if code in "fd" else 0
        if count > 1:
            v = list(v) if v is not None else []
            out += (v + [zero] * count)[:count]
        else:
            out.append(zero if v is None else v)
    return tuple(out)


def target_ids(rng) -> dict:
    return {"target_system": rng.choice((VEHICLE_SYSID, VEHICLE_SYSID, 0)),
            "target_component": rng.choice((AUTOPILOT_COMPID, 0))}  # fmt: skip


def _bad_float(rng):
    return rng.choice(BAD_FLOATS)


def _bad_double(rng):
    return rng.choice(BAD_DOUBLES)


def _command(rng) -> tuple[int, dict, str]:
    """A handled command whose parameter that matters is non-finite or huge (or an unknown one)."""
    cmd = rng.choice((CMD_ARM_DISARM, CMD_DO_SET_MODE, CMD_MISSION_START, CMD_DO_SET_MISSION_CURRENT,
                      CMD_REQUEST_MESSAGE, _mod.MAV_CMD_USER_1))  # fmt: skip
    params = {f"param{i}": 0.0 for i in range(1, 8)}
    if cmd == CMD_DO_SET_MODE and rng.random() < 0.5:
        params["param1"] = float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
        params["param2"] = _bad_float(rng)
        what = f"param2={params['param2']:g}"
    else:
        params["param1"] = _bad_float(rng)
        what = f"param1={params['param1']:g}"
    if cmd == _mod.MAV_CMD_USER_1:
        params.update({f"param{i}": _bad_float(rng) for i in range(1, 8)})
    return cmd, params, what


def _content_command_long(rng):
    cmd, params, what = _command(rng)
    return {**params, "command": cmd, "confirmation": rng.randrange(256), **target_ids(rng)}, f"{cmd} {what}"


def _content_command_int(rng):
    cmd, params, what = _command(rng)
    params = {k: v for k, v in params.items() if k in ("param1", "param2", "param3", "param4")}
    xy = rng.choice(((2**31 - 1, -(2**31)), (-(2**31), 2**31 - 1), (0, 0)))
    fields = {**params, "command": cmd, "x": xy[0], "y": xy[1], "z": _bad_float(rng), "frame": rng.randrange(256)}
    return {**fields, **target_ids(rng)}, f"{cmd} {what}"


def _content_set_mode(rng):
    mode = rng.choice((len(MODE_NAMES), 99, 2**31, 2**32 - 1, 255))
    base = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | rng.randrange(256)
    return {"custom_mode": mode, "base_mode": base, "target_system": VEHICLE_SYSID}, f"custom_mode={mode}"


def _param_names():
    try:
        from autopilot.laws.gain_parameters import NAMES, SETTABLE  # the run layer may look at the autopilot's names
    except ImportError:  # pragma: no cover - the generator without the autopilot package
        return ["H11"], {"H11"}
    return sorted(NAMES), SETTABLE


def _content_param_set(rng):
    names, settable = PARAMS
    if rng.random() < 0.8:
        pid = rng.choice(sorted(settable))
        boolean = pid.startswith("USE_")
        value = rng.choice((_NAN, _INF, -_INF) if boolean else (*BAD_FLOATS, 0.0, -1.0))
        what = f"{pid}={value:g}"
    else:
        pid = rng.choice(names) + "\xff"
        value = _bad_float(rng)
        what = "garbage param_id"
    raw = pid.encode("latin-1")[:16] if rng.random() < 0.9 else rng.randbytes(16)
    return {"param_id": raw, "param_value": value, "param_type": rng.randrange(256), **target_ids(rng)}, what


def _content_param_request_read(rng):
    index = rng.choice((32767, -2, 1000, -32768))
    raw = b"" if rng.random() < 0.5 else rng.randbytes(16)
    return {"param_index": index, "param_id": raw, **target_ids(rng)}, f"param_index={index}"


def _content_param_request_list(rng):
    # nothing in it can be out of range but its target: addressed to another system, it must be ignored
    # (answering a flood of them would be a parameter dump each)
    target = rng.randrange(VEHICLE_SYSID + 1, 255)
    return {"target_system": target, "target_component": rng.randrange(256)}, f"for system {target}"


def _bad_signal(rng) -> tuple[list, str]:
    """(c, n_terms, a[3], w[3], p[3]) of a signal that must be refused, and why."""
    c, n, a, w, p = 0.0, 1, [1.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.0, 0.0]
    way = rng.randrange(6)
    if way == 0:
        c = _bad_double(rng)
        why = f"c={c:g}"
    elif way == 1:
        n = rng.randrange(4, 256)
        why = f"n_terms={n}"
    elif way == 2:
        a[rng.randrange(3)] = _bad_double(rng)
        n, why = 3, "amplitude not finite or huge"
    elif way == 3:
        w[0] = rng.choice((1e308, -1e308, _NAN, _INF, 1e12))
        why = f"w={w[0]:g}"
    elif way == 4:
        p[0] = rng.choice((_NAN, _INF, -_INF))
        why = f"p={p[0]:g}"
    else:
        c, a[0] = rng.choice(((1e308, 1e308), (-1e308, 1e308), (1e300, -1e300)))
        why = f"{c:g} + {a[0]:g}*sin"
    return [c, n, a, w, p], why


def _signal_fields(prefix: str, sig) -> dict:
    c, n, a, w, p = sig
    return {f"{prefix}c": c, f"{prefix}n_terms": n, f"{prefix}a": a, f"{prefix}w": w, f"{prefix}p": p}


WIDE_LOW = [-1e6, 0, [0.0] * 3, [0.0] * 3, [0.0] * 3]  # a bound that is fine on its own
WIDE_UP = [1e6, 0, [0.0] * 3, [0.0] * 3, [0.0] * 3]
FAST_SINE_LOW = [-1.0, 1, [5.0, 0.0, 0.0], [40 * math.pi, 0.0, 0.0], [0.0] * 3]  # -1 + 5 sin(40 pi t)
CONST_UP_3 = [3.0, 0, [0.0] * 3, [0.0] * 3, [0.0] * 3]


def _content_heli_boundary(rng):
    bad, why = _bad_signal(rng)
    if rng.random() < 0.15:  # the finding: a fast sine below that reaches above the upper bound
        lower, upper, why = FAST_SINE_LOW, CONST_UP_3, "lower -1 + 5 sin(40 pi t) crosses upper 3"
    elif rng.random() < 0.5:
        lower, upper, why = bad, WIDE_UP, f"lower {why}"
    else:
        lower, upper, why = WIDE_LOW, bad, f"upper {why}"
    axis = rng.randrange(6) if rng.random() < 0.85 else rng.randrange(6, 256)
    fields = {**_signal_fields("lower_", lower), **_signal_fields("upper_", upper)}
    fields.update({"axis": axis, "seq": rng.randrange(65536), "activation_time_usec": _activation(rng)})
    return {**fields, **target_ids(rng)}, f"axis {axis}: {why}"


def _activation(rng) -> int:
    return rng.choice((0, 0, rng.randrange(1 << 64), (1 << 64) - 1))


def _content_heli_trajectory(rng):
    sig, why = _bad_signal(rng)
    if rng.random() < 0.85:
        axis = rng.choice(TRAJECTORY_AXES)
    else:
        axis = rng.choice([a for a in range(256) if a not in TRAJECTORY_AXES])
        sig, why = [0.0, 0, [0.0] * 3, [0.0] * 3, [0.0] * 3], f"axis {axis} has no trajectory"
    fields = {**_signal_fields("", sig), "axis": axis, "seq": rng.randrange(65536),
              "activation_time_usec": _activation(rng)}  # fmt: skip
    return {**fields, **target_ids(rng)}, f"axis {axis}: {why}"


def _content_heli_boundary_request(rng):
    axis = rng.randrange(6, 255)
    return {"axis": axis, **target_ids(rng)}, f"axis={axis}"


def _bad_mission_type(rng) -> int:
    return rng.choice([t for t in range(256) if t > MISSION_TYPE_RALLY and t != MISSION_TYPE_ALL])


def _content_mission_count(rng):
    if rng.random() < 0.5:
        fields = {"count": rng.randrange(65536), "mission_type": _bad_mission_type(rng), **target_ids(rng)}
        return fields, "mission_type"
    return {"count": 65535, "mission_type": MISSION_TYPE_MISSION, **target_ids(rng)}, "count=65535"


def _content_mission_item(rng, integer: bool):
    fields = {f"param{i}": _bad_float(rng) for i in range(1, 5)}
    if integer:
        fields.update({"x": rng.choice((2**31 - 1, -(2**31))), "y": rng.choice((2**31 - 1, -(2**31)))})
    else:
        fields.update({"x": _bad_float(rng), "y": _bad_float(rng)})
    fields.update({"z": _bad_float(rng), "seq": rng.randrange(65536), "command": rng.randrange(65536),
                   "frame": rng.randrange(256), "current": rng.randrange(256), "autocontinue": rng.randrange(256),
                   "mission_type": rng.randrange(256)})  # fmt: skip
    return {**fields, **target_ids(rng)}, "item out of any transfer, fields not finite"


def _content_mission_request(rng):
    seq = rng.choice((65535, 60000, rng.randrange(1000, 65536)))
    return {"seq": seq, "mission_type": rng.randrange(256), **target_ids(rng)}, f"seq={seq}"


def _content_mission_request_list(rng):
    return {"mission_type": _bad_mission_type(rng), **target_ids(rng)}, "mission_type"


def _content_mission_ack(rng):
    return {"type": rng.randrange(256), "mission_type": rng.randrange(256), **target_ids(rng)}, "unsolicited"


def _content_mission_set_current(rng):
    seq = rng.choice((65535, 60000, rng.randrange(1000, 65536)))
    return {"seq": seq, **target_ids(rng)}, f"seq={seq}"


def _content_heartbeat(rng):
    kind = MAV_TYPE_GCS if rng.random() < 0.5 else rng.randrange(60, 256)
    fields = {"type": kind, "autopilot": rng.randrange(20, 256), "base_mode": rng.randrange(256),
              "custom_mode": rng.randrange(1 << 32), "system_status": rng.randrange(9, 256),
              "mavlink_version": rng.choice((0, 255))}  # fmt: skip
    return fields, f"type={kind}, garbage fields"


def _content_system_time(rng):
    unix = rng.choice(((1 << 64) - 1, 1 << 63, UNIX_TIME_US, rng.randrange(1 << 64)))
    return {"time_unix_usec": unix, "time_boot_ms": rng.randrange(1 << 32)}, f"time_unix_usec={unix}"


def _content_odometry(rng):
    state = [0.0, 0.0, -10.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    for i in rng.sample(range(13), rng.randrange(1, 4)):
        state[i] = _bad_float(rng)
    names = ("x", "y", "z", "q", "vx", "vy", "vz", "rollspeed", "pitchspeed", "yawspeed")
    fields = dict(zip(names[:3], state[:3], strict=True))
    fields["q"] = state[3:7]
    fields.update(zip(names[4:], state[7:], strict=True))
    stamp = rng.choice(((1 << 64) - 1, rng.randrange(1 << 64), rng.randrange(0, 60_000_000)))
    fields.update({"time_usec": stamp, "pose_covariance": [_NAN], "velocity_covariance": [_NAN],
                   "quality": rng.randrange(256)})  # fmt: skip
    return fields, "state not finite or huge"


def _content_hil_actuator_controls(rng):
    controls = [0.0] * 16
    for i in rng.sample(range(4), rng.randrange(1, 5)):
        controls[i] = _bad_float(rng)
    stamp = rng.randrange(0, 60_000_000 // CONTROL_PERIOD_US) * CONTROL_PERIOD_US if rng.random() < 0.7 else (
        rng.randrange(1 << 64))  # fmt: skip
    return {"time_usec": stamp, "flags": HIL_LOCKSTEP_FLAG, "controls": controls,
            "mode": MAV_MODE_FLAG_SAFETY_ARMED}, "command not finite or huge, not from the autopilot"  # fmt: skip


def _content_positiontarget_ids(rng, integer: bool):
    fields = {name: _bad_float(rng) for name in ("vx", "vy", "vz", "afx", "afy", "afz", "yaw", "yaw_rate")}
    if integer:
        fields.update({"lat_int": 2**31 - 1, "lon_int": -(2**31), "alt": _bad_float(rng)})
    else:
        fields.update({"x": _bad_float(rng), "y": _bad_float(rng), "z": _bad_float(rng)})
    fields.update({"type_mask": 0, "coordinate_frame": rng.randrange(256), "time_boot_ms": rng.randrange(1 << 32)})
    return {**fields, **target_ids(rng)}, "target not finite"


def _content_partial_list(rng):
    start, end = rng.choice(((-1, -1), (5, 2), (30000, 32767), (-32768, 0), (0, -2)))
    return {"start_index": start, "end_index": end, "mission_type": rng.randrange(256), **target_ids(rng)}, (
        f"items {start}..{end}"
    )


def _content_ping(rng):
    stamp = rng.choice(((1 << 64) - 1, 0, rng.randrange(1 << 64)))
    return {"time_usec": stamp, "seq": rng.randrange(1 << 32), "target_system": rng.randrange(256),
            "target_component": rng.randrange(256)}, "a ping answered or addressed elsewhere"  # fmt: skip


def _content_timesync(rng):
    tc1, ts1 = rng.choice(((0, (1 << 63) - 1), (-(1 << 63), 0), (rng.randrange(1 << 62), -1), (0, 0)))
    return {"tc1": tc1, "ts1": ts1}, f"tc1={tc1} ts1={ts1}"


CONTENT_MESSAGES = {
    "COMMAND_LONG": _content_command_long,
    "COMMAND_INT": _content_command_int,
    "SET_MODE": _content_set_mode,
    "PARAM_SET": _content_param_set,
    "PARAM_REQUEST_READ": _content_param_request_read,
    "PARAM_REQUEST_LIST": _content_param_request_list,
    "HELI_BOUNDARY": _content_heli_boundary,
    "HELI_TRAJECTORY": _content_heli_trajectory,
    "HELI_BOUNDARY_REQUEST": _content_heli_boundary_request,
    "MISSION_COUNT": _content_mission_count,
    "MISSION_ITEM_INT": lambda rng: _content_mission_item(rng, True),
    "MISSION_ITEM": lambda rng: _content_mission_item(rng, False),
    "MISSION_REQUEST_INT": _content_mission_request,
    "MISSION_REQUEST": _content_mission_request,
    "MISSION_REQUEST_LIST": _content_mission_request_list,
    "MISSION_ACK": _content_mission_ack,
    "MISSION_SET_CURRENT": _content_mission_set_current,
    "MISSION_CLEAR_ALL": _content_mission_request_list,
    "MISSION_REQUEST_PARTIAL_LIST": _content_partial_list,
    "MISSION_WRITE_PARTIAL_LIST": _content_partial_list,
    "PING": _content_ping,
    "TIMESYNC": _content_timesync,
    "HEARTBEAT": _content_heartbeat,
    "SYSTEM_TIME": _content_system_time,
    "ODOMETRY": _content_odometry,
    "HIL_ACTUATOR_CONTROLS": _content_hil_actuator_controls,
    "SET_POSITION_TARGET_LOCAL_NED": lambda rng: _content_positiontarget_ids(rng, False),
    "SET_POSITION_TARGET_GLOBAL_INT": lambda rng: _content_positiontarget_ids(rng, True),
}  # fmt: skip
PARAMS = _param_names()
LAYOUTS = {name: _layout(name) for name in CONTENT_MESSAGES}


def layout_of(name: str):
    layout = LAYOUTS.get(name)
    if layout is None:
        layout = LAYOUTS[name] = _layout(name)
    return layout
