"""The parameter protocol's view of the gains: MAVLink names (16 chars) <-> Gains fields.

Every scalar gain is readable; ``SETTABLE`` ones can be changed in flight with PARAM_SET.
A change rebuilds the Gains tuple with the same field types, so the compiled step is reused, and
goes through every check the scenario loader makes (:func:`autopilot.gains.check`: E18, ranges and,
at the controller's period, the filters' discretisation), so flight accepts no gains a file could not,
and within an in-flight range (:data:`GAIN_MAX`): a file's finite gains have no ceiling, but a PARAM_SET
from the wire must not set H11 = 3.4e38 or K_RHO4 = 1e30 (a 100,000-frame burst of such values sends
the controller's output to inf, and the vehicle is lost within seconds). A switch (``USE_*``) takes 0 or 1.
"""

from __future__ import annotations

import math
import re

from .gains import FIELDS, check

NAMES = {name.upper()[:16]: name for name, default in FIELDS.items()}
SETTABLE = {"H11", "H12", "H21", "H22", "H31", "H32", "H41", "H42", "K_RHO1", "K_RHO2", "K_RHO3", "K_RHO4",
            "SPA_H_POS", "SPA_H_ATT", "USE_FLS", "USE_HODO", "USE_SPA", "USE_SPA_ATTITUDE", "THRUST_MAX",
            "TORQUE_MAX"}  # fmt: skip
ORDER = sorted(NAMES)
# the ceiling of an in-flight change of a backstepping gain (H*) or a compensator rate (K_RHO*): 60 times the
# largest shipped gain (h42 = 15.9); the K_RHO's are further held by E18 and, at the controller's period, by
# the Euler decay of rho (k_rho dt < 2, :func:`autopilot.gains.discretisation_problems`)
GAIN_MAX = 1000.0
CEILED = {field for field in FIELDS if re.fullmatch(r"h\d\d|k_rho\d", field)}


def value(gains, pname: str) -> float:
    return float(getattr(gains, NAMES[pname]))


def set_value(gains, pname: str, v: float, dt: float | None = None):
    """New gains with one parameter changed; raises ValueError when it may not or cannot be
    (``dt``: the controller's period, for the discretisation check)."""
    if pname not in NAMES:
        raise ValueError(f"unknown parameter {pname}")
    if pname not in SETTABLE:
        raise ValueError(f"{pname} is read-only")
    if not math.isfinite(v):
        raise ValueError(f"{pname} must be finite")
    field = NAMES[pname]
    default = FIELDS[field]
    if isinstance(default, bool):
        if v not in (0.0, 1.0):
            raise ValueError(f"{pname} must be 0 or 1")
        new = v == 1.0
    else:
        if v <= 0:
            raise ValueError(f"{pname} must be positive")
        if field.startswith("spa_h") and not v < 0.5:
            raise ValueError(f"{pname} must be below 0.5")
        if field in CEILED and v > GAIN_MAX:
            raise ValueError(f"{pname} must be at most {GAIN_MAX:g}")
        new = float(v)
    if field in ("thrust_max", "torque_max"):
        full = gains.thrust_fullscale if field == "thrust_max" else gains.torque_fullscale
        if new > full:
            raise ValueError(f"{pname} cannot exceed its full-scale value {full}")
    try:
        return check(gains._replace(**{field: new}), dt)
    except ValueError as exc:
        raise ValueError(f"{pname} = {v:g}: {exc}") from None
