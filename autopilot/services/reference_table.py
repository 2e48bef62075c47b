"""Desired trajectory and safety boundaries in force, with validated, timed updates.

Pure state, no I/O: the autopilot shell feeds it HELI_TRAJECTORY / HELI_BOUNDARY contents and
the simulated time; the compiled controller reads ``table`` (the REF_* rows of
:mod:`autopilot.laws.controller`). An update is checked when it arrives and switched in atomically
at its activation time; a refused one changes nothing. Result codes are HELI_RESULT's.

A signal is refused when a coefficient is not finite (NOT_FINITE), more than three sinusoids
are used (TOO_MANY_TERMS), or it leaves the limits of :mod:`helisitl.core.signals` (DENIED:
|c| + sum |a| above MAX_MAGNITUDE, a frequency above MAX_FREQUENCY rad/s, a phase above MAX_PHASE).
A boundary is refused too when the lower bound is not below the upper one at some time (INVERTED),
the gap is narrower than ``MIN_WIDTH`` somewhere so that the SPA margin leaves no room to fly
(NO_MARGIN), or a pitch bound comes within 10 deg of +-90 deg, where H(Omega) is singular (DENIED).
These hold for all t, exactly: the extremes come from the amplitudes (``value_range``), never from
samples, so no frequency slips between samples. Any update whose activation lies more than
``PAST_TOLERANCE_US`` in the past is refused (IN_PAST), one more than ``MAX_LEAD_US`` ahead or one
for later while ``MAX_PENDING`` updates already wait is refused (DENIED); one for now is always
considered. After a refusal, ``reason`` says why in words (the status text of the reference
service).

An activation time of 0 means "at once" (the time of arrival), as 0 does in MAVLink time
fields: a ground station need not know the simulated clock to change a bound now.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from helisitl.core.signals import MAX_TERMS, SIGNAL_WIDTH, Signal, SignalError, magnitude_problem, value_range
from helisitl.protocol.codec import fields_from_row
from helisitl.protocol.constants import (  # noqa: F401 - AXIS_* re-exported
    AXIS_NAMES,
    AXIS_PHI,
    AXIS_PSI,
    AXIS_THETA,
    AXIS_X,
    AXIS_Y,
    AXIS_Z,
    HELI_RESULT_ACCEPTED,
    HELI_RESULT_BAD_AXIS,
    HELI_RESULT_DENIED,
    HELI_RESULT_IN_PAST,
    HELI_RESULT_INVERTED,
    HELI_RESULT_NAMES,
    HELI_RESULT_NO_MARGIN,
    HELI_RESULT_NOT_FINITE,
    HELI_RESULT_TOO_MANY_TERMS,
)

from ..laws.controller import REF_LOW, REF_POS_D, REF_PSI_D, REF_SIZE, REF_UP

# HELI_RESULT codes, by the short names this module uses
ACCEPTED, NOT_FINITE, INVERTED, NO_MARGIN = HELI_RESULT_ACCEPTED, HELI_RESULT_NOT_FINITE, HELI_RESULT_INVERTED, \
    HELI_RESULT_NO_MARGIN  # fmt: skip
IN_PAST, BAD_AXIS, TOO_MANY_TERMS, DENIED = HELI_RESULT_IN_PAST, HELI_RESULT_BAD_AXIS, HELI_RESULT_TOO_MANY_TERMS, \
    HELI_RESULT_DENIED  # fmt: skip
RESULT_NAMES = HELI_RESULT_NAMES
TRAJECTORY_ROW = {AXIS_X: REF_POS_D, AXIS_Y: REF_POS_D + 1, AXIS_Z: REF_POS_D + 2, AXIS_PSI: REF_PSI_D}
MIN_WIDTH = (0.5, 0.5, 0.5, math.radians(2.0), math.radians(2.0), math.radians(2.0))
PITCH_LIMIT = math.radians(80.0)
PAST_TOLERANCE_US = 500_000
MAX_PENDING = 64  # timed updates waiting for their activation; a mission check looks at every one
MAX_LEAD_US = 86_400_000_000  # an activation at most a simulated day ahead (a run's longest duration)


class Refusal(Exception):
    """An update refused: ``code`` (HELI_RESULT) and the reason in words."""

    def __init__(self, code: int, reason: str):
        super().__init__(reason)
        self.code, self.reason = code, reason


def checked_terms(c, n_terms, a, w, p) -> tuple[float, tuple]:
    """(c, terms) of HELI_* fields, or Refusal: TOO_MANY_TERMS, NOT_FINITE, DENIED beyond MAX_MAGNITUDE
    (so that the extremes computed next cannot overflow)."""
    if n_terms > MAX_TERMS:
        raise Refusal(TOO_MANY_TERMS, f"{n_terms} sinusoids, at most {MAX_TERMS}")
    values = [c, *a[:n_terms], *w[:n_terms], *p[:n_terms]]
    if not all(math.isfinite(v) for v in values):
        raise Refusal(NOT_FINITE, "a coefficient is not finite")
    c, terms = float(c), tuple((float(a[i]), float(w[i]), float(p[i])) for i in range(n_terms))
    problem = magnitude_problem(c, terms)
    if problem:
        raise Refusal(DENIED, problem)
    return c, terms


def limited_signal(c: float, terms: tuple) -> Signal:
    """The Signal of checked (c, terms), or Refusal (DENIED) for a frequency or phase out of limits."""
    try:
        return Signal(c, terms)
    except SignalError as exc:
        raise Refusal(DENIED, str(exc)) from None


def row_extent(row) -> tuple[float, float]:
    """Lowest and highest value of a signal row over all t (exact, :func:`value_range`)."""
    values = row.tolist()  # plain floats: a few microseconds a row
    return value_range(values[0], [values[2 + 3 * i : 5 + 3 * i] for i in range(int(values[1]))])


POSITION_BOUND_ROWS = tuple(REF_LOW + axis for axis in range(3)) + tuple(REF_UP + axis for axis in range(3))


def _check_gap(axis: int, low: tuple, up: tuple) -> None:
    """INVERTED, NO_MARGIN or DENIED (pitch) for bounds (c, terms) whose magnitudes are in limits."""
    gap_min = value_range(up[0] - low[0], up[1] + tuple((-a, w, p) for a, w, p in low[1]))[0]
    if not gap_min > 0.0:
        raise Refusal(INVERTED, f"upper - lower falls to {gap_min:g}")
    if gap_min < MIN_WIDTH[axis]:
        raise Refusal(NO_MARGIN, f"upper - lower falls to {gap_min:g}, narrower than {MIN_WIDTH[axis]:g}")
    if axis == AXIS_THETA and (value_range(*up)[1] >= PITCH_LIMIT or value_range(*low)[0] <= -PITCH_LIMIT):
        raise Refusal(DENIED, f"a pitch bound reaches {math.degrees(PITCH_LIMIT):g} deg")


@dataclass
class References:
    """The reference table in force and the updates waiting for their activation time."""

    table: np.ndarray
    # (activation_us, seq, rows: {row index: signal row}, extents: {position bound row: (lo, hi)})
    pending: list = field(default_factory=list)
    has_trajectory: bool = True
    reason: str = ""  # why the last update was refused ("" after an accepted one)

    @classmethod
    def from_table(cls, table, has_trajectory=True) -> References:
        return cls(np.array(table, dtype=float), [], has_trajectory)

    def check_boundary(self, axis: int, lower, upper, activation_us: int, now_us: int) -> int:
        try:
            self._check_boundary(axis, lower, upper, activation_us, now_us)
        except Refusal as refusal:
            return refusal.code
        return ACCEPTED

    def _check_boundary(self, axis, lower, upper, activation_us, now_us) -> tuple[Signal, Signal]:
        if not 0 <= axis < 6:
            raise Refusal(BAD_AXIS, f"axis {axis}")
        low, up = checked_terms(*lower), checked_terms(*upper)
        self._check_time(activation_us, now_us)
        _check_gap(axis, low, up)  # before the frequency limit: an inverted bound is refused as INVERTED
        return limited_signal(*low), limited_signal(*up)

    def _check_time(self, activation_us, now_us) -> None:
        if activation_us + PAST_TOLERANCE_US < now_us:
            raise Refusal(IN_PAST, f"activation {activation_us} us is before now ({now_us} us)")
        if activation_us > now_us + MAX_LEAD_US:
            raise Refusal(DENIED, f"activation {activation_us} us is more than a day ahead")
        if activation_us > now_us and len(self.pending) >= MAX_PENDING:
            raise Refusal(DENIED, f"{MAX_PENDING} timed updates are already waiting")

    def propose_boundary(self, axis, lower, upper, activation_us, now_us, seq=0) -> int:
        activation_us = activation_us or now_us
        try:
            low, up = self._check_boundary(axis, lower, upper, activation_us, now_us)
        except Refusal as refusal:
            self.reason = refusal.reason
            return refusal.code
        self.reason = ""
        self._schedule(activation_us, seq, {REF_LOW + axis: low.row(), REF_UP + axis: up.row()}, now_us)
        return ACCEPTED

    def propose_trajectory(self, axis, signal, activation_us, now_us, seq=0) -> int:
        activation_us = activation_us or now_us
        try:
            if axis not in TRAJECTORY_ROW:
                raise Refusal(BAD_AXIS, f"axis {axis} has no trajectory")
            desired = limited_signal(*checked_terms(*signal))
            self._check_time(activation_us, now_us)
        except Refusal as refusal:
            self.reason = refusal.reason
            return refusal.code
        self.reason = ""
        self._schedule(activation_us, seq, {TRAJECTORY_ROW[axis]: desired.row()}, now_us)
        self.has_trajectory = True
        return ACCEPTED

    def _schedule(self, activation_us, seq, rows, now_us) -> None:
        extents = {index: row_extent(row) for index, row in rows.items() if index in POSITION_BOUND_ROWS}
        self.pending.append((max(activation_us, 0), seq, rows, extents))
        self.pending.sort(key=lambda u: u[0])
        self.activate(now_us)

    def activate(self, now_us: int) -> bool:
        """Switch in every update whose time has come; True if the table changed."""
        changed = False
        while self.pending and self.pending[0][0] <= now_us:
            _, _, rows, _ = self.pending.pop(0)
            for index, row in rows.items():
                self.table[index] = row
            changed = True
        return changed

    def position_envelope(self, now_us: int) -> list[tuple[float, float]]:
        """Per position axis (X, Y, Z), the lowest lower and the highest upper bound at any time,
        counting updates already accepted but not yet active: a point outside it is admitted by no
        boundary the vehicle will have (mission checks). Exact extremes, those of a pending update
        computed when it was accepted: a few lookups per update (at most MAX_PENDING), cheap on the
        control thread. ``now_us`` is kept for the callers."""
        out = []
        for axis in range(3):
            low, up = REF_LOW + axis, REF_UP + axis
            lows = [row_extent(self.table[low])[0]] + [ext[low][0] for *_, ext in self.pending if low in ext]
            ups = [row_extent(self.table[up])[1]] + [ext[up][1] for *_, ext in self.pending if up in ext]
            out.append((float(min(lows)), float(max(ups))))
        return out

    def boundary_fields(self, axis: int) -> tuple[tuple, tuple]:
        return fields_from_row(self.table[REF_LOW + axis]), fields_from_row(self.table[REF_UP + axis])

    def held_at(self, x: float, y: float, z: float, psi: float) -> np.ndarray:
        """A copy of the table whose trajectory holds the given point (mode HOLD)."""
        table = self.table.copy()
        for index, value in ((REF_POS_D, x), (REF_POS_D + 1, y), (REF_POS_D + 2, z), (REF_PSI_D, psi)):
            table[index] = 0.0
            table[index, 0] = value
        return table


def empty_table() -> np.ndarray:
    return np.zeros((REF_SIZE, SIGNAL_WIDTH))


def reference_table(data) -> np.ndarray:
    """The (REF_SIZE, SIGNAL_WIDTH) table of a parsed scenario, the layout the controller evaluates."""
    table = np.zeros((REF_SIZE, SIGNAL_WIDTH))
    for i, axis in enumerate(("X", "Y", "Z")):
        table[REF_POS_D + i] = data.trajectory[axis].row()
    table[REF_PSI_D] = data.trajectory["psi"].row()
    for i, axis in enumerate(AXIS_NAMES):
        table[REF_LOW + i] = data.lower[axis].row()
        table[REF_UP + i] = data.upper[axis].row()
    return table
