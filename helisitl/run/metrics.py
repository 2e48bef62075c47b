"""The metrics contract of ARCHITECTURE.md, computed from per-step series.

The same function serves the in-process run (``inprocess.series_from_runlog``) and the logs
(``heli-log metrics``, which builds the same series from MCAP), so both modes are scored
from the same float32 values. Error = state minus its safe reference (SPA + DSC output).

JSON keys: ``duration_s``; for each of X, Y, Z, phi, theta, psi: ``max_abs_error``,
``rms_error`` (after ``settle`` s; m or deg), ``convergence_time_s`` (first time after which
|error| stays below ``tol``, 0.1 m / 1 deg; null if it never does), ``violation_time_s``
(total time outside the boundary), ``min_margin`` (closest approach to a bound, negative when
outside; m or deg); ``max_thrust_N``, ``max_torque_Nm``; ``hodo_rms_error`` {d1, d2: [x, y, z]}
(RMS of D_hat minus the lumped disturbance D = d + Delta f - phi_hat after ``settle``);
plus ``lost`` (the run stopped early because the vehicle was lost).
"""

from __future__ import annotations

import math

import numpy as np

AXES = ("X", "Y", "Z", "phi", "theta", "psi")
DEG = 180.0 / math.pi


def convergence_time(t: np.ndarray, err: np.ndarray, tol: float) -> float | None:
    """First time after which |err| < tol for good; None if it is still >= tol at the end."""
    above = np.nonzero(np.abs(err) >= tol)[0]
    if above.size == 0:
        return 0.0
    last = above[-1]
    return None if last + 1 >= t.size else float(t[last + 1])


def _finite(x):
    return None if x is None or not math.isfinite(x) else float(x)


def compute(s: dict, settle: float = 10.0, tol_pos: float = 0.1, tol_deg: float = 1.0) -> dict:
    t = np.asarray(s["t"], float)
    dt = float(s["dt"])
    state, ref = np.asarray(s["state"], float), np.asarray(s["ref"], float)
    low, up = np.asarray(s["low"], float), np.asarray(s["up"], float)
    after = t >= settle
    result = {"duration_s": float(t[-1] + dt) if t.size else 0.0, "lost": bool(s.get("lost", False))}
    for i, axis in enumerate(AXES):
        scale = 1.0 if i < 3 else DEG
        err = (state[:, i] - ref[:, i]) * scale
        outside = (state[:, i] < low[:, i]) | (state[:, i] > up[:, i])
        margin = np.minimum(state[:, i] - low[:, i], up[:, i] - state[:, i]) * scale
        tail = err[after]
        result[axis] = {
            "max_abs_error": _finite(float(np.max(np.abs(tail)))) if tail.size else None,
            "rms_error": _finite(float(np.sqrt(np.mean(tail**2)))) if tail.size else None,
            "convergence_time_s": convergence_time(t, err, tol_pos if i < 3 else tol_deg),
            "violation_time_s": float(np.count_nonzero(outside) * dt),
            "min_margin": _finite(float(np.min(margin))) if margin.size else None,
        }
    result["max_abs_position_m"] = [
        _finite(float(np.max(np.abs(state[:, i])))) if t.size else None for i in range(3)
    ]  # Table 3's first column (E25): max_t |X|
    result["max_thrust_N"] = _finite(float(np.max(s["thrust"]))) if t.size else None
    result["max_torque_Nm"] = _finite(float(np.max(np.abs(s["torque"])))) if t.size else None
    result["hodo_rms_error"] = {}
    for key in ("d1", "d2"):
        diff = (np.asarray(s[f"{key}_hat"], float) - np.asarray(s[f"{key}_lumped"], float))[after]
        rms = np.sqrt(np.mean(diff**2, axis=0)) if diff.size else [math.nan] * 3
        result["hodo_rms_error"][key] = [_finite(float(v)) for v in rms]
    return result


def table(results: dict[str, dict]) -> str:
    """A Table 3-style text table: one row per run."""
    head = f"{'run':<16}{'max X (m)':>10}{'conv X (s)':>11}{'viol pos (s)':>13}{'viol att (s)':>13}" \
           f"{'max|eX| (m)':>12}{'lost':>6}"  # fmt: skip
    lines = [head, "-" * len(head)]
    for name, m in results.items():
        conv = m["X"]["convergence_time_s"]
        viol_pos = sum(m[a]["violation_time_s"] for a in AXES[:3])
        viol_att = sum(m[a]["violation_time_s"] for a in AXES[3:])
        max_x = m["max_abs_position_m"][0]
        err = m["X"]["max_abs_error"]
        lines.append(
            f"{name:<16}{_fmt(max_x, 10, 2)}{_fmt(conv, 11, 2)}{viol_pos:>13.3f}{viol_att:>13.3f}"
            f"{_fmt(err, 12, 3)}{('yes' if m['lost'] else 'no'):>6}"
        )
    return "\n".join(lines)


def _fmt(v, width, digits):
    return f"{'-':>{width}}" if v is None else f"{v:>{width}.{digits}f}"


def summary(m: dict) -> str:
    lines = [f"{'axis':<7}{'max|e|':>10}{'rms e':>10}{'conv (s)':>10}{'outside (s)':>13}{'min margin':>12}  m|deg"]
    for axis in AXES:
        a = m[axis]
        lines.append(
            f"{axis:<7}{_fmt(a['max_abs_error'], 10, 4)}{_fmt(a['rms_error'], 10, 4)}"
            f"{_fmt(a['convergence_time_s'], 10, 3)}{a['violation_time_s']:>13.3f}"
            f"{_fmt(a['min_margin'], 12, 3)}"
        )
    d1, d2 = m["hodo_rms_error"]["d1"], m["hodo_rms_error"]["d2"]
    lines.append(f"peak thrust {m['max_thrust_N']:.0f} N, peak torque {m['max_torque_Nm']:.0f} N m, "
                 f"duration {m['duration_s']:.3f} s{', VEHICLE LOST' if m['lost'] else ''}")  # fmt: skip
    lines.append("HODO rms error d1 " + ",".join(_fmt(v, 8, 4) for v in d1) + " m/s^2; d2 "
                 + ",".join(_fmt(v, 8, 4) for v in d2) + " rad/s^2")  # fmt: skip
    return "\n".join(lines)
