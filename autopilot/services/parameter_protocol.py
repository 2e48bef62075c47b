"""The MAVLink parameter protocol over the gains (:mod:`autopilot.laws.gain_parameters` names them) and the vehicle's
own parameter SYSID_MYGCS (ArduPilot's name: the system id of the ground station whose HEARTBEAT the
GCS-loss failsafe watches; 1..255, never the vehicle's own id; ``--gcs-sysid`` is its start value).

PARAM_REQUEST_LIST, PARAM_REQUEST_READ (by index, or by name when the index is -1) and PARAM_SET; a
parameter's answer is a PARAM_VALUE. A refused PARAM_SET of a parameter that exists (read-only, not finite,
or gains the scenario loader would refuse: :func:`autopilot.laws.gain_parameters.set_value`) changes nothing: it is
answered, as the parameter protocol asks, with PARAM_VALUE carrying the unchanged value, and a STATUSTEXT
says why. A read or set of a parameter that does not exist (name or index) is answered with PARAM_ERROR
MAV_PARAM_ERROR_DOES_NOT_EXIST, as the parameter protocol asks of a component that implements PARAM_ERROR
(there is no PARAM_VALUE to send for it).

Types: the gains are MAV_PARAM_TYPE_REAL32; the integers (a switch ``USE_*``, SYSID_MYGCS, the
controller's law and observer) MAV_PARAM_TYPE_INT32, as PX4 declares its integers: MAVSDK's Param plugin
lists only INT32 and REAL32 parameters (a UINT8 one is missing from ``get_all_params``). Integers travel
bytewise in the float field (the spec's encoding, advertised as MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE,
and what MAVSDK reads from any autopilot but ArduPilot). A PARAM_SET is also understood C-cast (MAVProxy
sends 1.0 for 1): this vehicle's integers lie in 0 .. 2**23, which bytewise are zero or denormal floats,
while a C-cast whole number is a normal float, so the two readings cannot be confused. Sans-IO:
:meth:`answer` takes a decoded message and returns the replies and status texts, :meth:`handle` the same
as effects (:mod:`autopilot.services.events`: the texts first); :attr:`gains` and :attr:`gcs_sysid` are in
force.
"""

from __future__ import annotations

import math
import struct

from helisitl.protocol.constants import (
    GCS_SYSID,
    MAV_PARAM_ERROR_DOES_NOT_EXIST,
    MAV_PARAM_TYPE_INT32,
    MAV_PARAM_TYPE_REAL32,
    SEVERITY_WARNING,
)

from ..laws import gain_parameters
from ..laws.gains import FIELDS
from .events import Reply, Status, reply

GCS_SYSID_PARAM = "SYSID_MYGCS"
ORDER = sorted([*gain_parameters.ORDER, GCS_SYSID_PARAM])  # param_index -> name
TYPES = {name: MAV_PARAM_TYPE_INT32 if isinstance(FIELDS[field], int) else MAV_PARAM_TYPE_REAL32  # bool is an int
         for name, field in gain_parameters.NAMES.items()}  # fmt: skip
TYPES[GCS_SYSID_PARAM] = MAV_PARAM_TYPE_INT32
SMALLEST_NORMAL = 2.0**-126  # float32: below it (and not zero), a float's bits are an integer below 2**23


def _param_id(msg) -> str:
    raw = msg.param_id
    return (raw if isinstance(raw, str) else raw.decode("ascii", "replace")).rstrip("\x00")


def encode(value: float, param_type: int) -> float:
    """PARAM_VALUE.param_value of ``value``: an integer's bytes in the float's (bytewise encoding)."""
    if param_type != MAV_PARAM_TYPE_INT32:
        return float(value)
    return struct.unpack("<f", struct.pack("<i", int(value)))[0]


def decode(raw: float, param_type: int) -> float:
    """The value a PARAM_SET's ``raw`` float means for a parameter of ``param_type``: for an integer, its
    bits when it is zero or denormal (bytewise), else the float itself (C-cast, for the checks to take or
    refuse with their reason)."""
    if param_type != MAV_PARAM_TYPE_INT32 or not abs(raw) < SMALLEST_NORMAL:
        return raw
    return float(struct.unpack("<i", struct.pack("<f", raw))[0])


class ParameterService:
    handles = ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET")

    def __init__(self, gains, control_dt_s: float | None = None, gcs_sysid: int = GCS_SYSID,
                 own_sysid: int | None = None):  # fmt: skip
        self.gains = gains
        self.control_dt_s = control_dt_s  # the controller's period: gains must keep its filters stable
        self.gcs_sysid, self.own_sysid = gcs_sysid, own_sysid

    def _value_of(self, pname: str) -> float:
        return float(self.gcs_sysid) if pname == GCS_SYSID_PARAM else gain_parameters.value(self.gains, pname)

    def value(self, pname: str) -> Reply:
        kind = TYPES[pname]
        return reply("PARAM_VALUE", pname.encode(), encode(self._value_of(pname), kind), kind, len(ORDER),
                     ORDER.index(pname))  # fmt: skip

    @staticmethod
    def _error(msg, pid: str, index: int) -> Reply:
        return reply("PARAM_ERROR", msg.get_srcSystem(), msg.get_srcComponent(), pid.encode()[:16], index,
                     MAV_PARAM_ERROR_DOES_NOT_EXIST)  # fmt: skip

    def handle(self, msg, now_us: int = 0) -> list:
        replies, statuses = self.answer(msg)
        return [*statuses, *replies]

    def answer(self, msg) -> tuple[list[Reply], list[Status]]:
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            return [self.value(pname) for pname in ORDER], []
        if kind == "PARAM_REQUEST_READ":
            pid, index = _param_id(msg), msg.param_index
            if index != -1:  # by index; the name is then ignored (common.xml)
                pid = ORDER[index] if 0 <= index < len(ORDER) else ""
            if pid not in TYPES:
                return [self._error(msg, _param_id(msg) if index == -1 else "", index)], []
            return [self.value(pid)], []
        if kind == "PARAM_SET":
            return self._set(msg, _param_id(msg))
        return [], []

    def _set(self, msg, pid: str) -> tuple[list[Reply], list[Status]]:
        if pid not in TYPES:
            return [self._error(msg, pid, -1)], [Status(f"param refused: unknown parameter {pid}", SEVERITY_WARNING)]
        v = decode(float(msg.param_value), TYPES[pid])
        try:
            if pid == GCS_SYSID_PARAM:
                self.gcs_sysid = self._checked_gcs_sysid(v)
            else:
                self.gains = gain_parameters.set_value(self.gains, pid, v, self.control_dt_s)
            statuses = [Status(f"param {pid} = {v:g}")]
        except ValueError as exc:
            statuses = [Status(f"param refused: {exc}", SEVERITY_WARNING)]
        return [self.value(pid)], statuses

    def _checked_gcs_sysid(self, v: float) -> int:
        if not math.isfinite(v) or v != math.floor(v) or not 1 <= v <= 255:
            raise ValueError(f"{GCS_SYSID_PARAM} must be a system id 1..255")
        if int(v) == self.own_sysid:
            raise ValueError(f"{GCS_SYSID_PARAM} cannot be the vehicle's own system id {self.own_sysid}")
        return int(v)
