"""Hostile MAVLink frames for tests and benches (issue 12): seeded, fast, labelled.

Kinds (:data:`KINDS`). The first six are broken frames that the receive path must drop and count
(:class:`~helisitl.protocol.frames.LinkCounters`); the last one is well formed and must be refused
by what handles it, changing nothing:

    random       random bytes (half of them behind a plausible MAVLink 2 header)
    bitflip      a good frame with 1-3 bits flipped
    truncated    a good frame cut short (at least one byte kept)
    oversized    a good frame with junk after it, or a header with kilobytes of junk
    bad_flags    a good frame (CRC recomputed) with an incompatibility flag nobody knows
    unknown_id   a good frame (CRC recomputed) under a message id outside the dialect
    bad_content  a good frame of a message the stack handles with NaN, inf or huge values in the
                 fields that matter, out-of-range enums, ids or counts (:data:`CONTENT_MESSAGES`)

A ground station's traffic (:func:`requests`, kind ``request``) is well formed with valid contents:
what any client may send (disarm without the force code, arm, every mode, mission start, current
item, message requests and intervals, mission and parameter transfers, forged SYSTEM_TIME) from
random system ids and from 255. The vehicle must answer it by the protocol, and no such frame from a
stranger may end a flight.

Every frame claims a message name (the bus key's last chunk, so it reaches that message's
subscribers) and a source: a foreign system (ground stations, strangers) or the vehicle's own ids
(spoofed). On the bus a broken frame is published under the key of the ids it claims (the vehicle's
keys too: the hot receive path must count it); a well-formed one under a foreign key only (on an
unauthenticated bus a sample under the vehicle's own key *is* the vehicle). Over UDP, every frame is
one datagram.

100,000 frames take about a second (:class:`~helisitl.protocol.frames.FastPacker`: one struct call
and a C CRC per frame). Each broken frame is checked against the receive path's own decoder and
drawn again in the rare case it is still a good frame, so the labels are exact.
"""

from __future__ import annotations

import dataclasses
import math
import random
import re

from helisitl.protocol import dialect
from helisitl.protocol.constants import (
    AUTOPILOT_COMPID,
    CMD_ARM_DISARM,
    CMD_DO_SET_MISSION_CURRENT,
    CMD_DO_SET_MODE,
    CMD_MISSION_START,
    CMD_REQUEST_CAPABILITIES,
    CMD_REQUEST_MESSAGE,
    FRAME_GLOBAL_INT,
    FRAME_LOCAL_NED,
    HIL_LOCKSTEP_FLAG,
    MAV_AUTOPILOT_INVALID,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    MAV_MODE_FLAG_SAFETY_ARMED,
    MAV_PARAM_TYPE_REAL32,
    MAV_TYPE_GCS,
    MISSION_ACCEPTED,
    MISSION_TYPE_ALL,
    MISSION_TYPE_MISSION,
    MISSION_TYPE_RALLY,
    MODE_NAMES,
    NAV_WAYPOINT,
    SIM_COMPID,
    TRAJECTORY_AXES,
)
from helisitl.protocol.frames import CRC_LEN, HEADER_V2, MAGIC_V2, FrameDecoder, FrameEncoder, _crc16

KINDS = ("random", "bitflip", "truncated", "oversized", "bad_flags", "unknown_id", "bad_content")
BROKEN_KINDS = KINDS[:-1]
DEFAULT_MIX = {"random": 0.12, "bitflip": 0.16, "truncated": 0.14, "oversized": 0.10, "bad_flags": 0.06,
               "unknown_id": 0.12, "bad_content": 0.30}  # fmt: skip
BROKEN_MIX = {k: v for k, v in DEFAULT_MIX.items() if k != "bad_content"}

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


def _values(layout, fields: dict) -> tuple:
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


def _target(rng) -> dict:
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
    return {**params, "command": cmd, "confirmation": rng.randrange(256), **_target(rng)}, f"{cmd} {what}"


def _content_command_int(rng):
    cmd, params, what = _command(rng)
    params = {k: v for k, v in params.items() if k in ("param1", "param2", "param3", "param4")}
    xy = rng.choice(((2**31 - 1, -(2**31)), (-(2**31), 2**31 - 1), (0, 0)))
    fields = {**params, "command": cmd, "x": xy[0], "y": xy[1], "z": _bad_float(rng), "frame": rng.randrange(256)}
    return {**fields, **_target(rng)}, f"{cmd} {what}"


def _content_set_mode(rng):
    mode = rng.choice((len(MODE_NAMES), 99, 2**31, 2**32 - 1, 255))
    base = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | rng.randrange(256)
    return {"custom_mode": mode, "base_mode": base, "target_system": VEHICLE_SYSID}, f"custom_mode={mode}"


def _param_names():
    try:
        from autopilot.params import NAMES, SETTABLE  # the run layer may look at the autopilot's names
    except ImportError:  # pragma: no cover - the generator without the autopilot package
        return ["H11"], {"H11"}
    return sorted(NAMES), SETTABLE


def _content_param_set(rng):
    names, settable = _PARAMS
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
    return {"param_id": raw, "param_value": value, "param_type": rng.randrange(256), **_target(rng)}, what


def _content_param_request_read(rng):
    index = rng.choice((32767, -2, 1000, -32768))
    raw = b"" if rng.random() < 0.5 else rng.randbytes(16)
    return {"param_index": index, "param_id": raw, **_target(rng)}, f"param_index={index}"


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
    return {**fields, **_target(rng)}, f"axis {axis}: {why}"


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
    return {**fields, **_target(rng)}, f"axis {axis}: {why}"


def _content_heli_boundary_request(rng):
    axis = rng.randrange(6, 255)
    return {"axis": axis, **_target(rng)}, f"axis={axis}"


def _bad_mission_type(rng) -> int:
    return rng.choice([t for t in range(256) if t > MISSION_TYPE_RALLY and t != MISSION_TYPE_ALL])


def _content_mission_count(rng):
    if rng.random() < 0.5:
        return {"count": rng.randrange(65536), "mission_type": _bad_mission_type(rng), **_target(rng)}, "mission_type"
    return {"count": 65535, "mission_type": MISSION_TYPE_MISSION, **_target(rng)}, "count=65535"


def _content_mission_item(rng, integer: bool):
    fields = {f"param{i}": _bad_float(rng) for i in range(1, 5)}
    if integer:
        fields.update({"x": rng.choice((2**31 - 1, -(2**31))), "y": rng.choice((2**31 - 1, -(2**31)))})
    else:
        fields.update({"x": _bad_float(rng), "y": _bad_float(rng)})
    fields.update({"z": _bad_float(rng), "seq": rng.randrange(65536), "command": rng.randrange(65536),
                   "frame": rng.randrange(256), "current": rng.randrange(256), "autocontinue": rng.randrange(256),
                   "mission_type": rng.randrange(256)})  # fmt: skip
    return {**fields, **_target(rng)}, "item out of any transfer, fields not finite"


def _content_mission_request(rng):
    seq = rng.choice((65535, 60000, rng.randrange(1000, 65536)))
    return {"seq": seq, "mission_type": rng.randrange(256), **_target(rng)}, f"seq={seq}"


def _content_mission_request_list(rng):
    return {"mission_type": _bad_mission_type(rng), **_target(rng)}, "mission_type"


def _content_mission_ack(rng):
    return {"type": rng.randrange(256), "mission_type": rng.randrange(256), **_target(rng)}, "unsolicited"


def _content_mission_set_current(rng):
    seq = rng.choice((65535, 60000, rng.randrange(1000, 65536)))
    return {"seq": seq, **_target(rng)}, f"seq={seq}"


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


def _content_position_target(rng, integer: bool):
    fields = {name: _bad_float(rng) for name in ("vx", "vy", "vz", "afx", "afy", "afz", "yaw", "yaw_rate")}
    if integer:
        fields.update({"lat_int": 2**31 - 1, "lon_int": -(2**31), "alt": _bad_float(rng)})
    else:
        fields.update({"x": _bad_float(rng), "y": _bad_float(rng), "z": _bad_float(rng)})
    fields.update({"type_mask": 0, "coordinate_frame": rng.randrange(256), "time_boot_ms": rng.randrange(1 << 32)})
    return {**fields, **_target(rng)}, "target not finite"


def _content_partial_list(rng):
    start, end = rng.choice(((-1, -1), (5, 2), (30000, 32767), (-32768, 0), (0, -2)))
    return {"start_index": start, "end_index": end, "mission_type": rng.randrange(256), **_target(rng)}, (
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
    "SET_POSITION_TARGET_LOCAL_NED": lambda rng: _content_position_target(rng, False),
    "SET_POSITION_TARGET_GLOBAL_INT": lambda rng: _content_position_target(rng, True),
}  # fmt: skip
_PARAMS = _param_names()
_LAYOUTS = {name: _layout(name) for name in CONTENT_MESSAGES}


class Generator:
    """Makes hostile frames from one seed (``random.Random``): the same seed, the same frames."""

    def __init__(self, seed: int = 0, mix: dict[str, float] | None = None, names=None):
        self.rng = random.Random(seed)
        self.mix = dict(DEFAULT_MIX if mix is None else mix)
        unknown = set(self.mix) - set(KINDS)
        if unknown:
            raise ValueError(f"unknown kinds {sorted(unknown)} (known: {', '.join(KINDS)})")
        self._packers: dict[tuple, object] = {}
        self._encoders: dict[tuple, FrameEncoder] = {}
        self._check = FrameDecoder()
        self._unknown_ids = [i for i in range(1, 1 << 16) if i not in _mod.mavlink_map][:4000] + [(1 << 24) - 1]
        self._names = list(CONTENT_MESSAGES if names is None else names)
        if set(self._names) - set(CONTENT_MESSAGES):
            raise ValueError(f"no hostile contents for {sorted(set(self._names) - set(CONTENT_MESSAGES))}")
        self._pool: list | None = None

    def _pack(self, src, name: str, fields: dict) -> bytes:
        packer = self._packers.get((src, name))
        if packer is None:
            enc = self._encoders.get(src)
            if enc is None:
                enc = self._encoders[src] = FrameEncoder(*src)
            packer = self._packers[(src, name)] = enc.packer(name)
        return packer.pack(_values(_LAYOUTS[name], fields))

    def _src(self) -> tuple[int, int]:
        return self.rng.choice(VEHICLE_IDS) if self.rng.random() < 0.5 else self.rng.choice(FOREIGN_IDS)

    def bad_content(self) -> HostileFrame:
        name = self.rng.choice(self._names)
        fields, what = CONTENT_MESSAGES[name](self.rng)
        src = self._src()
        key = src if src in FOREIGN_IDS else self.rng.choice(FOREIGN_KEYS)  # never under the vehicle's key
        return HostileFrame("bad_content", name, self._pack(src, name, fields), src, key, f"{name} {what}")

    def _good(self) -> tuple[str, tuple[int, int], bytes]:
        """A well-formed frame (zero contents) to break, from a pool made once."""
        if self._pool is None:
            self._pool = [(name, src, self._pack(src, name, {})) for name in self._names
                          for src in (*VEHICLE_IDS, *FOREIGN_IDS)]  # fmt: skip
        return self.rng.choice(self._pool)

    def broken(self, kind: str) -> HostileFrame:
        name, src, good = self._good()
        make = getattr(self, f"_{kind}")
        for _ in range(100):
            frame, what = make(good)
            # random bytes and flipped bits may (very rarely) make a good frame: draw again, so the
            # labels are exact; the other kinds are broken by construction
            if kind not in ("random", "bitflip") or self._check.validate(frame) is None:
                return HostileFrame(kind, name, frame, src, src, what)
        raise RuntimeError(f"could not break a {name} frame as {kind}")  # pragma: no cover

    def _random(self, good: bytes):
        rng = self.rng
        n = rng.randrange(1, 268)
        junk = rng.randbytes(n)
        if rng.random() < 0.5 and n > HEADER_V2 + CRC_LEN:
            junk = bytes((MAGIC_V2, n - HEADER_V2 - CRC_LEN, 0)) + junk[3:]  # a plausible header
            return junk, "random bytes behind a plausible header"
        return junk, "random bytes"

    def _bitflip(self, good: bytes):
        frame = bytearray(good)
        flips = self.rng.randrange(1, 4)
        for _ in range(flips):
            bit = self.rng.randrange(len(frame) * 8)
            frame[bit // 8] ^= 1 << (bit % 8)
        return bytes(frame), f"{flips} bits flipped"

    def _truncated(self, good: bytes):
        cut = self.rng.randrange(1, len(good))
        return good[:cut], f"cut to {cut} of {len(good)} bytes"

    def _oversized(self, good: bytes):
        if self.rng.random() < 0.03:
            n = self.rng.randrange(2_000, 60_000)
            return good[:HEADER_V2] + self.rng.randbytes(n), f"{n} bytes of junk behind a header"
        extra = self.rng.randrange(1, 64)
        return good + self.rng.randbytes(extra), f"{extra} bytes after the frame"

    def _recrc(self, frame: bytearray, crc_extra: int) -> bytes:
        crc = _crc16(frame[1:-CRC_LEN], crc_extra)
        frame[-2], frame[-1] = crc & 0xFF, crc >> 8
        return bytes(frame)

    def _bad_flags(self, good: bytes):
        frame = bytearray(good)
        frame[2] = self.rng.randrange(1, 128) << 1  # never the signed bit alone: an unknown flag
        extra = _mod.mavlink_map[_msgid(frame)].crc_extra
        return self._recrc(frame, extra), f"incompat_flags={frame[2]:#x}"

    def _unknown_id(self, good: bytes):
        frame = bytearray(good)
        msgid = self.rng.choice(self._unknown_ids)
        frame[7:10] = bytes((msgid & 0xFF, (msgid >> 8) & 0xFF, msgid >> 16))
        return self._recrc(frame, self.rng.randrange(256)), f"message id {msgid}"

    def frame(self, kind: str | None = None) -> HostileFrame:
        if kind is None:
            kind = self.rng.choices(list(self.mix), weights=list(self.mix.values()))[0]
        return self.bad_content() if kind == "bad_content" else self.broken(kind)

    def frames(self, n: int) -> list[HostileFrame]:
        kinds = self.rng.choices(list(self.mix), weights=list(self.mix.values()), k=n)
        return [self.frame(kind) for kind in kinds]


# -- a ground station's well-formed traffic ------------------------------------------------------------
FORCE_DISARM = 21196  # COMMAND_LONG ARM_DISARM param2 that forces a disarm in flight (ArduPilot, PX4): never sent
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
    return {**fields, "command": cmd, "confirmation": rng.randrange(3), **_target(rng)}, what


def _request_command_int(rng):
    cmd, p, what = _request_command(rng)
    fields = {f"param{i + 1}": v for i, v in enumerate(p[:4])}
    fields.update({"x": 0, "y": 0, "z": p[6], "frame": FRAME_GLOBAL_INT})
    return {**fields, "command": cmd, **_target(rng)}, what


def _request_set_mode(rng):
    mode = rng.choice(sorted(MODE_NAMES))
    return {"custom_mode": mode, "base_mode": MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            "target_system": VEHICLE_SYSID}, f"mode {MODE_NAMES[mode]}"  # fmt: skip


def _request_mission(rng):
    kind = rng.choice(("MISSION_REQUEST_LIST", "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_REQUEST_INT",
                       "MISSION_ACK", "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT"))  # fmt: skip
    fields = {"mission_type": MISSION_TYPE_MISSION, **_target(rng)}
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
    names, _settable = _PARAMS
    way = rng.randrange(20)
    if way == 0:  # a whole dump each: rare
        return "PARAM_REQUEST_LIST", _target(rng), "list"
    name = rng.choice(names)
    if way < 12:
        index = rng.randrange(len(names)) if rng.random() < 0.3 else -1
        fields = {"param_id": b"" if index >= 0 else name.encode(), "param_index": index, **_target(rng)}
        return "PARAM_REQUEST_READ", fields, f"read {name if index < 0 else index}"
    value = _DEFAULT_VALUES.get(name, 0.0)  # its value in the shipped gains: a set that changes nothing
    return "PARAM_SET", {"param_id": name.encode(), "param_value": value, "param_type": MAV_PARAM_TYPE_REAL32,
                         **_target(rng)}, f"set {name}={value:g}"  # fmt: skip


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
        from autopilot.params import value

        from . import scenario
    except ImportError:  # pragma: no cover - the generator without the autopilot package
        return {}
    gains = scenario.load("hover").gains
    return {name: value(gains, name) for name in _PARAMS[0]}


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
        frame = packer.pack(_values(_layout_of(name), fields))
        out.append(HostileFrame("request", name, frame, src, src, f"{name} {what}"))
    return out


def _layout_of(name: str):
    layout = _LAYOUTS.get(name)
    if layout is None:
        layout = _LAYOUTS[name] = _layout(name)
    return layout


def _msgid(frame) -> int:
    return frame[7] | (frame[8] << 8) | (frame[9] << 16)


def generate(n: int = 100_000, seed: int = 0, mix: dict[str, float] | None = None, names=None) -> list[HostileFrame]:
    """``n`` hostile frames from ``seed`` (the kinds in proportion ``mix``, default :data:`DEFAULT_MIX`),
    claiming to be any of ``names`` (default: every message of :data:`CONTENT_MESSAGES`)."""
    return Generator(seed, mix, names).frames(n)


def lockstep_frames(n: int, seed: int, name: str = "ODOMETRY") -> list[HostileFrame]:
    """``n`` broken frames of message ``name`` for a private lockstep line (``heli-lockstep/<run>/<s>/<c>/<name>``):
    only broken ones, since a well-formed sample on a sender's own line *is* that sender (its reader
    names the sender by the key, as on the run's keys)."""
    return generate(n, seed, BROKEN_MIX, names=(name,))


def tally(frames) -> dict[str, dict[str, int]]:
    """Per kind: frames, and how many of them claim the vehicle's ids (spoofed)."""
    out = {k: {"frames": 0, "spoofed": 0} for k in KINDS}
    for f in frames:
        out[f.kind]["frames"] += 1
        out[f.kind]["spoofed"] += f.spoofed
    return out


def expected_drops(frames, *, datagrams: bool = False):
    """The :class:`LinkCounters` the receive path must end with after ``frames``: each as one bus sample
    (``decode``; the recorder files a sample of whole frames frame by frame and any other sample as one
    bad frame, :func:`helisitl.logs.recorder.sample_frames`, which counts these frames alike) or one UDP
    datagram (``decode_datagram``: a datagram may hold back-to-back frames, so a good frame with junk
    after it passes and the junk is counted)."""
    check = FrameDecoder()
    for f in frames:
        if datagrams:
            check.decode_datagram(f.frame)
        else:
            check.validate(f.frame)
    return check.counters
