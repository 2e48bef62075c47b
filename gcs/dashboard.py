"""What ``heli-gcs watch`` shows, as a pure function of the messages it was given (sans-IO).

:class:`DashboardModel` takes decoded MAVLink messages (:meth:`~DashboardModel.note`) and the vehicle's
joined STATUSTEXTs (:meth:`~DashboardModel.text`, joined by :class:`gcs.Vehicle`) and answers
:meth:`~DashboardModel.state`: a :class:`DashboardState` of

- the simulated time (the simulator's own SYSTEM_TIME only, the Vehicle's clock rule) and the simulator's
  real-time factor (its NAMED_VALUE_FLOAT ``rtf``);
- the autopilot's mode and arming (its HEARTBEAT);
- each axis (X, Y, Z in m; phi, theta, psi in rad) with its state (LOCAL_POSITION_NED, ATTITUDE), the
  bounds in force and the tracking error (the controller's HELI_CTRL_POS / HELI_CTRL_ATT: z1, z3) and the
  margin to the nearer bound;
- the HODO estimates d1_hat, d2_hat against the simulator's truth d1, d2 (HELI_SIM_TRUTH);
- the autopilot's link counters (HELI_LINK_STATS) and the newest texts.

Nothing here draws: :func:`bar`, :func:`number` and :func:`vector` are the text the shell
(:mod:`gcs.dashboard_view`) puts on the screen. A message from another system, or a field that is not a
finite number, changes nothing.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque

from helisitl.protocol.constants import (
    AUTOPILOT_COMPID,
    AXIS_NAMES,
    MAV_MODE_FLAG_SAFETY_ARMED,
    MODE_NAMES,
    SIM_COMPID,
)

TEXTS_SHOWN = 8
LINK_FIELDS = ("frames_ok", "bad_crc", "bad_length", "bad_signature", "unknown_id", "resends", "late")


@dataclasses.dataclass(frozen=True)
class Axis:
    name: str
    value: float | None = None  # the state: m, or rad for the angles
    lower: float | None = None  # the bounds in force
    upper: float | None = None
    error: float | None = None  # the controller's tracking error (state minus its reference)

    @property
    def margin(self) -> float | None:
        """Distance to the nearer bound (negative outside them)."""
        if None in (self.value, self.lower, self.upper):
            return None
        return min(self.value - self.lower, self.upper - self.value)


@dataclasses.dataclass(frozen=True)
class DashboardState:
    time_s: float | None = None
    rtf: float | None = None
    mode: str | None = None
    armed: bool | None = None
    axes: tuple[Axis, ...] = tuple(Axis(n) for n in AXIS_NAMES)
    d1_hat: tuple | None = None
    d1: tuple | None = None
    d2_hat: tuple | None = None
    d2: tuple | None = None
    link: dict | None = None
    texts: tuple[str, ...] = ()
    messages: int = 0  # messages taken from the vehicle and the simulator


def _vector(values) -> tuple | None:
    try:
        out = tuple(float(x) for x in values)
    except (TypeError, ValueError):
        return None
    return out if len(out) == 3 and all(math.isfinite(x) for x in out) else None


def _keep(slots: list, index: int, value) -> None:
    """A good value replaces the old one; a bad one (None) leaves it."""
    if value is not None:
        slots[index] = value


class DashboardModel:
    def __init__(self, sysid: int = 1):
        self.vehicle, self.simulator = (sysid, AUTOPILOT_COMPID), (sysid, SIM_COMPID)
        self._clock_us: int | None = None
        self._rtf = None
        self._beat = None
        self._state = [None, None]  # position, attitude
        self._ctrl = [None, None]  # (bound_low, bound_up, error) of HELI_CTRL_POS, HELI_CTRL_ATT
        self._hat = [None, None]
        self._truth = [None, None]
        self._link = None
        self._texts: deque = deque(maxlen=TEXTS_SHOWN)
        self._count = 0

    def note(self, msg) -> None:
        source = (msg.get_srcSystem(), msg.get_srcComponent())
        kind = msg.get_type()
        if source == self.simulator:
            self._count += 1
            self._simulator(kind, msg)
        elif source == self.vehicle:
            self._count += 1
            self._autopilot(kind, msg)

    def text(self, text: str) -> None:
        """A STATUSTEXT of the vehicle, joined (the Vehicle joins chunked ones)."""
        self._texts.append(str(text))

    def _simulator(self, kind: str, msg) -> None:
        if kind == "SYSTEM_TIME":
            stamp = msg.time_unix_usec
            if 0 < stamp < 1 << 62:
                self._clock_us = stamp if self._clock_us is None else max(self._clock_us, stamp)
        elif kind == "NAMED_VALUE_FLOAT" and msg.name == "rtf" and math.isfinite(msg.value):
            self._rtf = float(msg.value)
        elif kind == "HELI_SIM_TRUTH":
            truth = [_vector(msg.d1), _vector(msg.d2)]
            if None not in truth:
                self._truth = truth

    def _autopilot(self, kind: str, msg) -> None:
        if kind == "HEARTBEAT":
            self._beat = (MODE_NAMES.get(msg.custom_mode, str(msg.custom_mode)),
                          bool(msg.base_mode & MAV_MODE_FLAG_SAFETY_ARMED))  # fmt: skip
        elif kind == "LOCAL_POSITION_NED":
            _keep(self._state, 0, _vector((msg.x, msg.y, msg.z)))
        elif kind == "ATTITUDE":
            _keep(self._state, 1, _vector((msg.roll, msg.pitch, msg.yaw)))
        elif kind in ("HELI_CTRL_POS", "HELI_CTRL_ATT"):
            loop = kind == "HELI_CTRL_ATT"
            ctrl = tuple(_vector(v) for v in ((msg.bound_low, msg.bound_up, msg.z3) if loop else
                                              (msg.bound_low, msg.bound_up, msg.z1)))  # fmt: skip
            hat = _vector(msg.d2_hat if loop else msg.d1_hat)
            if None not in ctrl and hat is not None:  # one bad field: the whole message is refused
                self._ctrl[loop], self._hat[loop] = ctrl, hat
        elif kind == "HELI_LINK_STATS":
            self._link = {name: int(getattr(msg, name)) for name in LINK_FIELDS}

    def state(self) -> DashboardState:
        axes = []
        for k, name in enumerate(AXIS_NAMES):
            loop, i = divmod(k, 3)
            value = self._state[loop]
            low, up, err = self._ctrl[loop] or (None, None, None)
            axes.append(Axis(name, *(None if v is None else v[i] for v in (value, low, up, err))))
        beat = self._beat or (None, None)
        return DashboardState(
            time_s=None if self._clock_us is None else self._clock_us * 1e-6, rtf=self._rtf, mode=beat[0],
            armed=beat[1], axes=tuple(axes), d1_hat=self._hat[0], d1=self._truth[0], d2_hat=self._hat[1],
            d2=self._truth[1], link=None if self._link is None else dict(self._link), texts=tuple(self._texts),
            messages=self._count,
        )  # fmt: skip


# -- the text of the view (no terminal needed) ------------------------------------------------------------------
def bar(axis: Axis, width: int = 40) -> str:
    """``[----|------]``: the bounds' span in ``width`` cells with the state's cell marked (``<``/``>`` at the
    ends when it is outside them), or dots when the bounds are not known."""
    if None in (axis.value, axis.lower, axis.upper) or not axis.upper > axis.lower:
        return "[" + "." * width + "]"
    cells = ["-"] * width
    share = (axis.value - axis.lower) / (axis.upper - axis.lower)
    if share < 0:
        cells[0] = "<"
    elif share > 1:
        cells[-1] = ">"
    else:
        cells[min(width - 1, int(share * width))] = "|"
    return "[" + "".join(cells) + "]"


def number(value, digits: int = 2) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def vector(values, digits: int = 3) -> str:
    return "-" if values is None else "(" + ",".join(f"{x:.{digits}f}" for x in values) + ")"
