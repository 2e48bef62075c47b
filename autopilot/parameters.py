"""The MAVLink parameter protocol over the gains (:mod:`autopilot.params` names them).

PARAM_REQUEST_LIST, PARAM_REQUEST_READ (by name or index) and PARAM_SET; every answer is a
PARAM_VALUE. A refused PARAM_SET changes nothing and is reported. Sans-IO: :meth:`handle`
takes a decoded message and returns the replies and status texts; :attr:`gains` is in force.
"""

from __future__ import annotations

from helisitl.protocol.constants import MAV_PARAM_TYPE_REAL32, SEVERITY_WARNING

from . import params as params_mod
from .events import Reply, Status, reply


def _param_id(msg) -> str:
    return msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else msg.param_id.decode()


class ParameterService:
    def __init__(self, gains):
        self.gains = gains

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
                self.gains = params_mod.set_value(self.gains, pid, float(msg.param_value))
                statuses = [Status(f"param {pid} = {msg.param_value:g}")]
            except ValueError as exc:
                statuses = [Status(f"param refused: {exc}", SEVERITY_WARNING)]
            return ([self.value(pid)] if pid in params_mod.NAMES else []), statuses
        return [], []
