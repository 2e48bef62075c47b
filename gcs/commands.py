"""What the ground station asks of the vehicle besides missions: time-varying bounds and trajectories
(HELI_BOUNDARY, HELI_TRAJECTORY and their acks), arming and modes (COMMAND_LONG). Each call waits for the
vehicle's answer and raises :class:`~gcs.errors.Refused` with its result code, or times out in simulated
time; axes are named or numbered, signals given as text or :class:`~helisitl.core.signals.Signal`, in
degrees on the angle axes (the CLI's and the scenario files' unit)."""

from __future__ import annotations

import math

from helisitl.core.signals import Signal, parse
from helisitl.protocol.codec import fields_from_row, row_from_fields
from helisitl.protocol.constants import ANGLE_AXES as _ANGLE_AXES
from helisitl.protocol.constants import (
    AXIS_ALL,
    AXIS_NAMES,
    CMD_ARM_DISARM,
    CMD_DO_SET_MODE,
    HELI_RESULT_ACCEPTED,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    MODE_NAMES,
    MODES,
    TRAJECTORY_AXES,
)
from helisitl.protocol.constants import HELI_RESULT_NAMES as RESULT_NAMES

from .errors import Refused

ANGLE_AXES = set(_ANGLE_AXES)


def axis_index(axis) -> int:
    if isinstance(axis, int) and 0 <= axis < len(AXIS_NAMES):
        return axis
    names = {n.lower(): i for i, n in enumerate(AXIS_NAMES)}
    key = str(axis).strip().lower()
    if key not in names:
        raise ValueError(f"unknown axis {axis!r} (axes: {', '.join(AXIS_NAMES)})")
    return names[key]


def as_signal(value, axis: int) -> Signal:
    """Text or number, in degrees for the angle axes (the CLI's and the scenario files' unit)."""
    if isinstance(value, Signal):
        return value
    return parse(value, math.pi / 180 if axis in ANGLE_AXES else 1.0)


class BoundaryService:
    def __init__(self, vehicle):
        self.v = vehicle

    def set(self, axis, lower, upper, at: float | None = None, timeout_sim: float = 10.0) -> None:
        """Bounds of one axis from ``at`` (simulated s; None: now). Text or Signal; degrees for angles."""
        v, index = self.v, axis_index(axis)
        lo, up = fields_from_row(as_signal(lower, index).row()), fields_from_row(as_signal(upper, index).row())
        seq = v.next_seq()
        activation = 0 if at is None else int(round(at * 1e6))
        v.send(v.mav.heli_boundary_encode(*v.target, seq, index, activation, *lo, *up))
        ack = v.wait_for(lambda m: m.get_type() == "HELI_BOUNDARY_ACK" and v.for_me(m) and m.seq == seq
                         and m.axis == index, f"boundary {AXIS_NAMES[index]}", timeout_sim)  # fmt: skip
        if ack.result != HELI_RESULT_ACCEPTED:
            raise Refused(f"boundary {AXIS_NAMES[index]}", ack.result, RESULT_NAMES[ack.result])

    def get(self, axis=None, timeout_sim: float = 10.0) -> dict[str, tuple[Signal, Signal]]:
        """The bounds in force: {axis name: (lower, upper)} as Signals in SI units (radians)."""
        v = self.v
        axes = list(range(len(AXIS_NAMES))) if axis is None else [axis_index(axis)]
        v.send(v.mav.heli_boundary_request_encode(*v.target, AXIS_ALL if axis is None else axes[0]))
        got = {}

        def collect(m):
            if m.get_type() == "HELI_BOUNDARY" and v.for_me(m) and m.axis in axes:
                got[m.axis] = m
            return len(got) == len(axes)

        v.wait_for(collect, "boundary get", timeout_sim)
        out = {}
        for index in axes:
            m = got[index]
            lower = Signal.from_row(_row(m.lower_c, m.lower_n_terms, m.lower_a, m.lower_w, m.lower_p))
            upper = Signal.from_row(_row(m.upper_c, m.upper_n_terms, m.upper_a, m.upper_w, m.upper_p))
            out[AXIS_NAMES[index]] = (lower, upper)
        return out


def _row(c, n, a, w, p):
    return row_from_fields(c, n, a, w, p)


class TrajectoryService:
    def __init__(self, vehicle):
        self.v = vehicle

    def set(self, axis, signal, at: float | None = None, timeout_sim: float = 10.0) -> None:
        """Desired trajectory of X, Y, Z (m) or psi (text in degrees) from ``at`` (simulated s; None: now)."""
        v, index = self.v, axis_index(axis)
        if index not in TRAJECTORY_AXES:
            raise ValueError(f"a trajectory is set for X, Y, Z or psi, not {AXIS_NAMES[index]}")
        c, n, a, w, p = fields_from_row(as_signal(signal, index).row())
        seq = v.next_seq()
        activation = 0 if at is None else int(round(at * 1e6))
        v.send(v.mav.heli_trajectory_encode(*v.target, seq, index, activation, c, n, a, w, p))
        ack = v.wait_for(lambda m: m.get_type() == "HELI_TRAJECTORY_ACK" and v.for_me(m) and m.seq == seq
                         and m.axis == index, f"trajectory {AXIS_NAMES[index]}", timeout_sim)  # fmt: skip
        if ack.result != HELI_RESULT_ACCEPTED:
            raise Refused(f"trajectory {AXIS_NAMES[index]}", ack.result, RESULT_NAMES[ack.result])


class ActionService:
    def __init__(self, vehicle):
        self.v = vehicle

    def arm(self) -> None:
        self.v.command(CMD_ARM_DISARM, 1.0, what="arm")

    def disarm(self) -> None:
        self.v.command(CMD_ARM_DISARM, 0.0, what="disarm")

    def set_mode(self, name) -> None:
        number = name if isinstance(name, int) else MODES.get(str(name).lower())
        if number is None:
            raise ValueError(f"unknown mode {name!r} (modes: {', '.join(MODES)})")
        self.v.command(CMD_DO_SET_MODE, float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(number),
                       what=f"mode {MODE_NAMES.get(number, number)}")  # fmt: skip
