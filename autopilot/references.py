"""Desired trajectory and safety boundaries in force, with validated, timed updates.

Pure state, no I/O: the autopilot shell feeds it HELI_TRAJECTORY / HELI_BOUNDARY contents and
the simulated time; the compiled controller reads ``table`` (the REF_* rows of
:mod:`autopilot.controller`). An update is checked when it arrives and switched in atomically
at its activation time; a refused one changes nothing. Result codes are HELI_RESULT's.

A boundary is refused when a coefficient is not finite (NOT_FINITE), more than three
sinusoids are used (TOO_MANY_TERMS), the lower bound is not below the upper one somewhere in
the next ``HORIZON_S`` seconds after activation (INVERTED), the gap is narrower than
``MIN_WIDTH`` so that the SPA margin leaves no room to fly (NO_MARGIN), the activation lies
more than ``PAST_TOLERANCE_US`` in the past (IN_PAST), or a pitch bound comes within 10 deg
of +-90 deg, where H(Omega) is singular (DENIED).

An activation time of 0 means "at once" (the time of arrival), as 0 does in MAVLink time
fields: a ground station need not know the simulated clock to change a bound now.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from helisitl.core.signals import MAX_TERMS, SIGNAL_WIDTH
from helisitl.protocol.codec import fields_from_row, row_from_fields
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

from .controller import REF_LOW, REF_POS_D, REF_PSI_D, REF_SIZE, REF_UP

# HELI_RESULT codes, by the short names this module uses
ACCEPTED, NOT_FINITE, INVERTED, NO_MARGIN = HELI_RESULT_ACCEPTED, HELI_RESULT_NOT_FINITE, HELI_RESULT_INVERTED, \
    HELI_RESULT_NO_MARGIN  # fmt: skip
IN_PAST, BAD_AXIS, TOO_MANY_TERMS, DENIED = HELI_RESULT_IN_PAST, HELI_RESULT_BAD_AXIS, HELI_RESULT_TOO_MANY_TERMS, \
    HELI_RESULT_DENIED  # fmt: skip
RESULT_NAMES = HELI_RESULT_NAMES
TRAJECTORY_ROW = {AXIS_X: REF_POS_D, AXIS_Y: REF_POS_D + 1, AXIS_Z: REF_POS_D + 2, AXIS_PSI: REF_PSI_D}
HORIZON_S = 600.0
MIN_WIDTH = (0.5, 0.5, 0.5, math.radians(2.0), math.radians(2.0), math.radians(2.0))
PITCH_LIMIT = math.radians(80.0)
PAST_TOLERANCE_US = 500_000


def sample(row, t: np.ndarray) -> np.ndarray:
    out = np.full_like(t, row[0])
    for i in range(int(row[1])):
        out += row[2 + 3 * i] * np.sin(row[3 + 3 * i] * t + row[4 + 3 * i])
    return out


def _check_row(c, n_terms, a, w, p) -> int:
    if n_terms > MAX_TERMS:
        return TOO_MANY_TERMS
    values = [c, *a[:n_terms], *w[:n_terms], *p[:n_terms]]
    return ACCEPTED if all(math.isfinite(v) for v in values) else NOT_FINITE


@dataclass
class References:
    """The reference table in force and the updates waiting for their activation time."""

    table: np.ndarray
    pending: list = field(default_factory=list)  # (activation_us, seq, rows: {row index: signal row})
    has_trajectory: bool = True

    @classmethod
    def from_table(cls, table, has_trajectory=True) -> References:
        return cls(np.array(table, dtype=float), [], has_trajectory)

    def check_boundary(self, axis: int, lower, upper, activation_us: int, now_us: int) -> int:
        if not 0 <= axis < 6:
            return BAD_AXIS
        for fields_ in (lower, upper):
            result = _check_row(*fields_)
            if result != ACCEPTED:
                return result
        if activation_us + PAST_TOLERANCE_US < now_us:
            return IN_PAST
        lo, up = row_from_fields(*lower), row_from_fields(*upper)
        t = activation_us * 1e-6 + np.linspace(0.0, HORIZON_S, 12001)
        low_t, up_t = sample(lo, t), sample(up, t)
        gap = up_t - low_t
        if np.any(gap <= 0):
            return INVERTED
        if np.min(gap) < MIN_WIDTH[axis]:
            return NO_MARGIN
        if axis == AXIS_THETA and (np.max(up_t) >= PITCH_LIMIT or np.min(low_t) <= -PITCH_LIMIT):
            return DENIED
        return ACCEPTED

    def propose_boundary(self, axis, lower, upper, activation_us, now_us, seq=0) -> int:
        activation_us = activation_us or now_us
        result = self.check_boundary(axis, lower, upper, activation_us, now_us)
        if result == ACCEPTED:
            rows = {REF_LOW + axis: row_from_fields(*lower), REF_UP + axis: row_from_fields(*upper)}
            self._schedule(activation_us, seq, rows, now_us)
        return result

    def propose_trajectory(self, axis, signal, activation_us, now_us, seq=0) -> int:
        if axis not in TRAJECTORY_ROW:
            return BAD_AXIS
        activation_us = activation_us or now_us
        result = _check_row(*signal)
        if result != ACCEPTED:
            return result
        if activation_us + PAST_TOLERANCE_US < now_us:
            return IN_PAST
        self._schedule(activation_us, seq, {TRAJECTORY_ROW[axis]: row_from_fields(*signal)}, now_us)
        self.has_trajectory = True
        return ACCEPTED

    def _schedule(self, activation_us, seq, rows, now_us) -> None:
        self.pending.append((max(activation_us, 0), seq, rows))
        self.pending.sort(key=lambda u: u[0])
        self.activate(now_us)

    def activate(self, now_us: int) -> bool:
        """Switch in every update whose time has come; True if the table changed."""
        changed = False
        while self.pending and self.pending[0][0] <= now_us:
            _, _, rows = self.pending.pop(0)
            for index, row in rows.items():
                self.table[index] = row
            changed = True
        return changed

    def position_envelope(self, now_us: int, samples: int = 6001) -> list[tuple[float, float]]:
        """Per position axis (X, Y, Z), the lowest lower and the highest upper bound over the next
        ``HORIZON_S`` seconds, counting updates already accepted but not yet active: a point
        outside it is admitted by no boundary the vehicle will have (mission checks)."""
        t = now_us * 1e-6 + np.linspace(0.0, HORIZON_S, samples)
        tables = [self.table] + [rows for _, _, rows in self.pending]
        out = []
        for axis in range(3):
            lows = [sample(tb[REF_LOW + axis], t).min() for tb in tables if _has(tb, REF_LOW + axis)]
            ups = [sample(tb[REF_UP + axis], t).max() for tb in tables if _has(tb, REF_UP + axis)]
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


def _has(rows, index: int) -> bool:
    """``rows`` is the full table (an array) or the {row index: row} of a pending update."""
    return isinstance(rows, np.ndarray) or index in rows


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
