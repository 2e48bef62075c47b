"""The MAVLink parameter protocol over the gains (:mod:`autopilot.params` names them).

PARAM_REQUEST_LIST, PARAM_REQUEST_READ (by name or index) and PARAM_SET; every answer is a
PARAM_VALUE. A refused PARAM_SET (read-only, not finite, or gains the scenario loader would refuse:
:func:`autopilot.params.set_value`) changes nothing: it is answered, as the parameter protocol
asks, with PARAM_VALUE carrying the unchanged value, and a STATUSTEXT says why. Sans-IO: :meth:`handle`
takes a decoded message and returns the replies and status texts; :attr:`gains` is in force.
"""

from __future__ import annotations

from helisitl.protocol.constants import MAV_PARAM_TYPE_REAL32, SEVERITY_WARNING

from . import params as params_mod
from .events import Reply, Status, reply


def _param_id(msg) -> str:
    raw = msg.param_id
    return (raw if isinstance(raw, str) else raw.decode("ascii", "replace")).rstrip("\x00")


class ParameterService:
    def __init__(self, gains, control_dt_s: float | None = None):
        self.gains = gains
        self.control_dt_s = control_dt_s  # the controller's period: gains must keep its filters stable

    def value(self, pname: str) -> Reply:
        return reply("PARAM_VALUE", pname.encode(), params_mod.value(self.gains, pname), MAV_PARAM_TYPE_REAL32,
                     len(params_mod.ORDER), params_mod.ORDER.index(pname))  # fmt: skip

    def handle(self, msg) -> tuple[list[Reply], list[Status]]:
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            return [self.value(pname) for pname in params_mod.ORDER], []
        if kind == "PARAM_REQUEST_READ":
            pid = _param_id(msg)
            if msg.param_index >= 0 and msg.param_index < len(params_mod.ORDER):
                pid = params_mod.ORDER[msg.param_index]
            return ([self.value(pid)] if pid in params_mod.NAMES else []), []
        if kind == "PARAM_SET":
            pid = _param_id(msg)
            try:
                self.gains = params_mod.set_value(self.gains, pid, float(msg.param_value), self.control_dt_s)
                statuses = [Status(f"param {pid} = {msg.param_value:g}")]
            except ValueError as exc:
                statuses = [Status(f"param refused: {exc}", SEVERITY_WARNING)]
            return ([self.value(pid)] if pid in params_mod.NAMES else []), statuses
        return [], []
