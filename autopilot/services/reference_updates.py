"""HELI_TRAJECTORY / HELI_BOUNDARY / HELI_BOUNDARY_REQUEST over :class:`autopilot.services.reference_table.References`.

Every update is answered with its HELI_RESULT (an ack to its sender); a refused boundary or
trajectory is also reported in a status text that says why (``References.reason``). A boundary
request is answered with the bounds in force, one HELI_BOUNDARY per axis (HELI_AXIS, or AXIS_ALL
for all six). Sans-IO: :meth:`answer` takes a
decoded message and the simulated time and returns the replies and status texts; :meth:`handle` the same as
effects (:mod:`autopilot.services.events`).
"""

from __future__ import annotations

from helisitl.protocol.constants import AXIS_ALL, AXIS_NAMES, HELI_RESULT_ACCEPTED, HELI_RESULT_NAMES, SEVERITY_WARNING

from .events import Reply, Status, reply


class ReferenceService:
    handles = ("HELI_TRAJECTORY", "HELI_BOUNDARY", "HELI_BOUNDARY_REQUEST")

    def __init__(self, refs):
        self.refs = refs  # References: the table the controller reads

    def handle(self, msg, now_us: int) -> list:
        replies, statuses = self.answer(msg, now_us)
        return [*replies, *statuses]

    def answer(self, msg, now_us: int) -> tuple[list[Reply], list[Status]]:
        kind, src = msg.get_type(), (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "HELI_TRAJECTORY":
            signal = (msg.c, msg.n_terms, msg.a, msg.w, msg.p)
            result = self.refs.propose_trajectory(msg.axis, signal, msg.activation_time_usec, now_us, msg.seq)
            return [reply("HELI_TRAJECTORY_ACK", *src, msg.seq, msg.axis, result)], self._refused(
                "trajectory", msg.axis, result
            )
        if kind == "HELI_BOUNDARY":
            lower = (msg.lower_c, msg.lower_n_terms, msg.lower_a, msg.lower_w, msg.lower_p)
            upper = (msg.upper_c, msg.upper_n_terms, msg.upper_a, msg.upper_w, msg.upper_p)
            result = self.refs.propose_boundary(msg.axis, lower, upper, msg.activation_time_usec, now_us, msg.seq)
            return [reply("HELI_BOUNDARY_ACK", *src, msg.seq, msg.axis, result)], self._refused(
                "boundary", msg.axis, result
            )
        if kind == "HELI_BOUNDARY_REQUEST":
            n_axes = len(AXIS_NAMES)
            axes = range(n_axes) if msg.axis == AXIS_ALL else ([msg.axis] if msg.axis < n_axes else [])
            out = []
            for axis in axes:
                lower, upper = self.refs.boundary_fields(axis)
                out.append(reply("HELI_BOUNDARY", *src, 0, axis, 0, *lower, *upper))
            return out, []
        return [], []

    def _refused(self, what: str, axis: int, result: int) -> list[Status]:
        if result == HELI_RESULT_ACCEPTED:
            return []
        name = AXIS_NAMES[axis] if axis < len(AXIS_NAMES) else str(axis)
        why = f" ({self.refs.reason})" if self.refs.reason else ""
        return [Status(f"{what} {name} refused: {HELI_RESULT_NAMES[result]}{why}", SEVERITY_WARNING)]
