"""Steering from the viewer: the live view's services and parameters, relayed as MAVLink by a Vehicle.

Services (JSON request, JSON response), each one call of the scripting API, so each is what
``heli-gcs`` would send, and its response is the autopilot's MAVLink answer:

- ``arm``, ``disarm``: ``{}``;  ``set_mode``: ``{"mode": "hold"}``;
- ``set_boundary``: ``{"axis": "X", "lower": "3 + 0.6*cos(0.02*t)", "upper": "14", "at": null}`` (HELI_BOUNDARY);
- ``set_trajectory``: ``{"axis": "Z", "signal": "-10 + 1*sin(0.2*t)"}`` (HELI_TRAJECTORY);
- ``goto``: ``{"x": 5, "y": 0, "z": -12}``: constant trajectories of X, Y and Z (in trajectory mode).

The response is ``{"accepted": true}`` or ``{"accepted": false, "result": CODE, "reason": "..."}`` (the ack's
result, e.g. HELI_RESULT_INVERTED for a lower bound above the upper one; ``result`` null when no answer came
in time). A request that cannot be sent (unknown axis or mode, a signal that does not parse) is a service
failure with the reason, and nothing is sent.

Parameters: the controller's gains (the autopilot's REAL32 parameters), read with PARAM_REQUEST_LIST and
set with PARAM_SET; the value returned is the one the autopilot's PARAM_VALUE says is in force (unchanged
when it refused). One lock serialises the calls: the Vehicle is one conversation.
"""

from __future__ import annotations

import threading
import time

from gcs.errors import Refused, TimedOut
from helisitl.core.signals import SignalError
from helisitl.protocol.constants import MAV_PARAM_TYPE_REAL32

PARAM_WAIT_S = 10.0  # simulated seconds for a parameter's answer
LIST_QUIET_S = 2.0  # simulated seconds without a new PARAM_VALUE that end a list
_OBJECT = {"type": "object"}


def _props(**kinds) -> dict:
    return {"type": "object", "properties": {k: {"type": v} for k, v in kinds.items()}}


RESPONSE = _props(accepted="boolean", result="integer", reason="string")
SERVICES = (
    ("arm", _OBJECT), ("disarm", _OBJECT), ("set_mode", _props(mode="string")),
    ("set_boundary", _props(axis="string", lower="string", upper="string", at="number")),
    ("set_trajectory", _props(axis="string", signal="string", at="number")),
    ("goto", _props(x="number", y="number", z="number")),
)  # fmt: skip


def _text(request: dict, key: str) -> str:
    value = request.get(key)
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return repr(float(value))
    if not isinstance(value, str) or not value.strip():
        raise ValueError(f"{key!r} is missing (a signal text such as '3 + 0.6*cos(0.02*t)', or a number)")
    return value


def _at(request: dict) -> float | None:
    at = request.get("at")
    if at is None:
        return None
    if isinstance(at, bool) or not isinstance(at, (int, float)):
        raise ValueError("'at' is a simulated time in seconds")
    return float(at)


class Steering:
    """The :class:`helisitl.transport.live.server.Control` of a vehicle (a :class:`gcs.Vehicle` whose
    transport also takes PARAM_VALUE)."""

    def __init__(self, vehicle):
        self.v = vehicle
        self.lock = threading.Lock()
        self.gains: dict[str, float] = {}

    def services(self) -> list[tuple[str, dict, dict]]:
        return [(name, request, RESPONSE) for name, request in SERVICES]

    def idle(self) -> None:
        """Keep the vehicle's subscriptions drained and its clock current between calls."""
        if self.lock.acquire(blocking=False):
            try:
                self._take(self.v.pump())
            finally:
                self.lock.release()

    def call(self, name: str, request: dict) -> dict:
        with self.lock:
            try:
                self._do(name, request)
            except Refused as exc:
                return {"accepted": False, "result": exc.code, "reason": str(exc)}
            except TimedOut as exc:
                return {"accepted": False, "result": None, "reason": str(exc)}
            except SignalError as exc:
                raise ValueError(f"{name}: {exc}") from None
        return {"accepted": True}

    def _do(self, name: str, r: dict) -> None:
        v = self.v
        if name == "arm":
            v.action.arm()
        elif name == "disarm":
            v.action.disarm()
        elif name == "set_mode":
            v.action.set_mode(_text(r, "mode"))
        elif name == "set_boundary":
            v.boundaries.set(_text(r, "axis"), _text(r, "lower"), _text(r, "upper"), at=_at(r))
        elif name == "set_trajectory":
            v.trajectory.set(_text(r, "axis"), _text(r, "signal"), at=_at(r))
        elif name == "goto":
            point = [r.get(k) for k in "xyz"]
            if not all(isinstance(p, (int, float)) and not isinstance(p, bool) for p in point):
                raise ValueError("goto takes numbers x, y and z (metres, NED)")
            for axis, p in zip("XYZ", point, strict=True):
                v.trajectory.set(axis, repr(float(p)))
        else:
            raise ValueError(f"no service {name!r}")

    # -- parameters -------------------------------------------------------------------------
    def _take(self, msgs) -> dict[str, float]:
        got = {}
        for m in msgs:
            if m.get_type() == "PARAM_VALUE" and self.v.from_vehicle(m) and m.param_type == MAV_PARAM_TYPE_REAL32:
                got[m.param_id] = self.gains[m.param_id] = float(m.param_value)
        return got

    def _collect(self, until, timeout_sim: float) -> None:
        """Take PARAM_VALUEs until ``until()``, or ``timeout_sim`` simulated seconds (the Vehicle's wall limit)."""
        v, wall0, sim0 = self.v, time.monotonic(), self.v.time()
        while not until():
            self._take(v.pump())
            sim = v.time()
            if sim0 is None:
                sim0 = sim
            late = sim is not None and sim0 is not None and sim - sim0 >= timeout_sim
            if late or time.monotonic() - wall0 > v.wall_factor * timeout_sim + v.wall_grace:
                return
            time.sleep(0.005)

    def get_parameters(self, names: list[str]) -> dict[str, float]:
        with self.lock:
            if not self.gains or any(n not in self.gains for n in names):
                self._list()
            return {k: x for k, x in self.gains.items() if not names or k in names}

    def _list(self) -> None:
        v = self.v
        v.send(v.mav.param_request_list_encode(*v.target))
        last = {"n": -1, "t": v.time()}

        def quiet() -> bool:  # a list ends when no new gain came for LIST_QUIET_S simulated seconds
            now = v.time()
            if len(self.gains) != last["n"] or last["t"] is None:
                last["n"], last["t"] = len(self.gains), now
            return now is not None and now - last["t"] > LIST_QUIET_S

        self._collect(quiet, PARAM_WAIT_S)

    def set_parameters(self, values: dict[str, float]) -> dict[str, float]:
        with self.lock:
            v = self.v
            answered = {}
            for name, value in values.items():
                if not isinstance(name, str) or not 0 < len(name) <= 16:
                    continue
                v.send(v.mav.param_set_encode(*v.target, name.encode(), float(value), MAV_PARAM_TYPE_REAL32))
                self.gains.pop(name, None)
                self._collect(lambda n=name: n in self.gains, PARAM_WAIT_S)
                if name in self.gains:
                    answered[name] = self.gains[name]
            return answered
