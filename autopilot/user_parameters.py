"""The MAVLink parameter protocol over a user's controller's parameters (:mod:`autopilot.api`), beside the gains.

:class:`UserParameters` stands where :class:`autopilot.services.parameter_protocol.ParameterService` does
and answers for both: a user's parameter by its name upper-cased (16 characters at most, as every
PARAM_* id), MAV_PARAM_TYPE_REAL32, listed after the gains (indices ``len(gains' list)`` onwards; every
PARAM_VALUE's ``param_count`` is the sum). A PARAM_SET outside the declared range changes nothing and is
answered, as the gains' are, with the unchanged value and a STATUSTEXT saying why; a set value reaches
the controller at its next frame. Everything else is the gains' service's (its attributes, too). A
user's parameter named like a gain takes that name over MAVLink. Sans-IO, like the service it wraps.
"""

from __future__ import annotations

from helisitl.protocol.constants import MAV_PARAM_TYPE_REAL32, SEVERITY_WARNING

from .api import ControllerError
from .services.events import Reply, Status, reply
from .services.parameter_protocol import ParameterService, _param_id


class UserParameters:
    handles = ParameterService.handles

    def __init__(self, base: ParameterService, law):
        object.__setattr__(self, "base", base)
        object.__setattr__(self, "law", law)
        object.__setattr__(self, "names", {name.upper()[:16]: name for name in law.reg.parameters})
        object.__setattr__(self, "order", sorted(self.names))

    def __getattr__(self, name):  # gains, gcs_sysid, ...: the gains' service's
        return getattr(self.base, name)

    def __setattr__(self, name, value):  # control_dt_s and the like go to the gains' service
        setattr(self.base, name, value)

    @property
    def count(self) -> int:
        return len(self.base_order()) + len(self.order)

    def base_order(self) -> list[str]:
        from .services.parameter_protocol import ORDER

        return ORDER

    def value(self, pid: str) -> Reply:
        return reply("PARAM_VALUE", pid.encode(), float(self.law.params[self.names[pid]]), MAV_PARAM_TYPE_REAL32,
                     self.count, len(self.base_order()) + self.order.index(pid))  # fmt: skip

    def _counted(self, replies: list) -> list:
        for r in replies:
            if isinstance(r, Reply) and r.name == "PARAM_VALUE":
                r.fields["param_count"] = self.count
        return replies

    def handle(self, msg, now_us: int = 0) -> list:
        kind = msg.get_type()
        pid = _param_id(msg) if kind != "PARAM_REQUEST_LIST" else ""
        if kind == "PARAM_REQUEST_LIST":
            return [*self._counted(self.base.handle(msg, now_us)), *(self.value(p) for p in self.order)]
        if kind == "PARAM_REQUEST_READ":
            index = msg.param_index
            own = index - len(self.base_order())
            if index == -1 and pid in self.names:
                return [self.value(pid)]
            if index != -1 and 0 <= own < len(self.order):
                return [self.value(self.order[own])]
        if kind == "PARAM_SET" and pid in self.names:
            v = float(msg.param_value)
            try:
                self.law.set_parameter(self.names[pid], v)
                status = Status(f"param {pid} = {v:g}")
            except ControllerError as exc:
                status = Status(f"param refused: {exc}", SEVERITY_WARNING)
            return [status, self.value(pid)]
        return self._counted(self.base.handle(msg, now_us))
