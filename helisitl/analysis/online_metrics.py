"""The metrics of :mod:`helisitl.analysis.metrics`, gathered frame by frame inside the compiled loop.

A Monte Carlo batch cannot afford the per-frame log and its NumPy pass (~0.16 s per 180 s run,
as long as the run itself), so the loop reduces as it goes. Every value is the
one ``metrics.compute(inprocess.series_from_runlog(log))`` returns for the same run, bit for bit:
``record`` is called at the control-frame steps (k % N == 0) with the frame index, the row
the in-process log would get, and ``finish`` gets the frame count and the frame period.

- the order-free reductions (time outside a bound, closest approach, max |X|, thrust and
  torque peaks) are kept online from the float32 values the log would hold, with NumPy's NaN
  rules (a NaN anywhere makes a max or min NaN, reported as null);
- the errors whose RMS NumPy sums pairwise (tracking error per axis, HODO error per
  component) go into two scratch arrays of 6 floats per frame, reused from run to run, and
  :func:`finish` applies compute()'s own NumPy expressions and ``metrics.convergence_time``.

``finish`` builds the contract keys of ``compute`` (ARCHITECTURE.md's --metrics-json: duration_s,
lost, per axis max_abs_error, rms_error, convergence_time_s, violation_time_s, min_margin,
max_abs_position_m, max_thrust_N, max_torque_Nm, hodo_rms_error); ``tests/test_montecarlo.py``
holds them equal to :func:`contract` of ``compute``, so a seed replayed with ``heli-sitl run
--in-process --seed N --metrics-json`` gives the batch's numbers exactly. The diagnostic keys
of ``compute`` (vs_spa, vs_desired, vs_delta3, rate_rms_deg_s, torque_rms_Nm, torque_at_limit_s,
torque_at_limit_after_startup_s, oscillation) are not gathered here (README, Monte Carlo).
"""

from __future__ import annotations

import math

import numpy as np

from helisitl.analysis import metrics
from helisitl.core import ctrl_layout as c
from helisitl.core.jit import njit

DEG = metrics.DEG
# accumulator layout (float64): per axis i of metrics.AXES
A_OUTSIDE = 0  # steps outside [low, up]
A_MARGIN = 6  # min over steps of min(s - low, up - s), in m or deg (NaN once any is NaN)
A_POS = 12  # max |X|, |Y|, |Z|
A_THRUST = 15  # max thrust
A_TORQUE = 16  # max |torque|
ACC_SIZE = 17
SCRATCH_WIDTH = 6  # tracking error per axis; HODO error d1 (3) then d2 (3)


AXIS_KEYS = ("max_abs_error", "rms_error", "convergence_time_s", "violation_time_s", "min_margin")
TOP_KEYS = ("duration_s", "lost", "max_abs_position_m", "max_thrust_N", "max_torque_Nm", "hodo_rms_error")


def contract(m: dict) -> dict:
    """The part of a ``metrics.compute`` dictionary that :func:`finish` gathers (the contract keys)."""
    out = {key: m[key] for key in TOP_KEYS}
    out.update({axis: {key: m[axis][key] for key in AXIS_KEYS} for axis in metrics.AXES})
    return out


def new_accumulator() -> np.ndarray:
    acc = np.zeros(ACC_SIZE)
    acc[A_MARGIN : A_MARGIN + 6] = math.inf
    acc[A_POS:] = -math.inf
    return acc


@njit
def _f32(v):
    """The value as the float32 log holds it."""
    return np.float64(np.float32(v))  # float() of a float32 stays float32 in numba


@njit
def _max(a, v):
    """np.max's rule: NaN wins."""
    if a != a or v != v:
        return math.nan
    return v if v > a else a


@njit
def _min(a, v):
    if a != a or v != v:
        return math.nan
    return v if v < a else a


@njit
def record(k, meas, out, truth, cmd, acc, err, hodo):
    """Fold frame k (the row the log would get) into ``acc``; its errors into row k of the scratch."""
    for i in range(6):
        scale = 1.0 if i < 3 else DEG
        s = _f32(meas[i] if i < 3 else meas[3 + i])
        if i < 3:
            ref, low, up = _f32(out[c.O_POS_R + i]), _f32(out[c.O_PLOW + i]), _f32(out[c.O_PUP + i])
        else:
            ref, low, up = _f32(out[c.O_ATT_R + i - 3]), _f32(out[c.O_ALOW + i - 3]), _f32(out[c.O_AUP + i - 3])
        err[k, i] = (s - ref) * scale
        if s < low or s > up:
            acc[A_OUTSIDE + i] += 1.0
        a, b = s - low, up - s
        margin = math.nan if a != a or b != b else min(a, b) * scale
        acc[A_MARGIN + i] = _min(acc[A_MARGIN + i], margin)
        if i < 3:
            acc[A_POS + i] = _max(acc[A_POS + i], abs(s))
    acc[A_THRUST] = _max(acc[A_THRUST], _f32(cmd[0]))
    for j in range(1, 4):
        acc[A_TORQUE] = _max(acc[A_TORQUE], abs(_f32(cmd[j])))
    for j in range(3):
        lumped1 = _f32(truth[j]) + _f32(truth[6 + j]) - _f32(out[c.O_FLS1 + j])
        lumped2 = _f32(truth[3 + j]) + _f32(truth[9 + j]) - _f32(out[c.O_FLS2 + j])
        hodo[k, j] = _f32(out[c.O_D1 + j]) - lumped1
        hodo[k, 3 + j] = _f32(out[c.O_D2 + j]) - lumped2


def finish(acc, err, hodo, n: int, dt_us: int, dt: float, lost: bool, settle: float = 10.0,
           tol_pos: float = 0.1, tol_deg: float = 1.0) -> dict:  # fmt: skip
    """The metrics dictionary of ``metrics.compute`` from a run of ``n`` frames of ``dt_us`` each."""
    t = (np.arange(n, dtype=np.int64) * dt_us) * 1e-6
    after = t >= settle
    first = int(np.argmax(after)) if after.any() else n
    f = metrics._finite
    result = {"duration_s": float(t[-1] + dt) if n else 0.0, "lost": bool(lost)}
    for i, axis in enumerate(metrics.AXES):
        e = np.ascontiguousarray(err[:n, i])
        tail = e[first:]
        result[axis] = {
            "max_abs_error": f(float(np.max(np.abs(tail)))) if tail.size else None,
            "rms_error": f(float(np.sqrt(np.mean(tail**2)))) if tail.size else None,
            "convergence_time_s": metrics.convergence_time(t, e, tol_pos if i < 3 else tol_deg),
            "violation_time_s": float(acc[A_OUTSIDE + i] * dt),
            "min_margin": f(float(acc[A_MARGIN + i])) if n else None,
        }
    result["max_abs_position_m"] = [f(float(acc[A_POS + i])) if n else None for i in range(3)]
    result["max_thrust_N"] = f(float(acc[A_THRUST])) if n else None
    result["max_torque_Nm"] = f(float(acc[A_TORQUE])) if n else None
    result["hodo_rms_error"] = {}
    for j, key in enumerate(("d1", "d2")):
        diff = np.ascontiguousarray(hodo[first:n, 3 * j : 3 * j + 3])
        rms = np.sqrt(np.mean(diff**2, axis=0)) if diff.size else [math.nan] * 3
        result["hodo_rms_error"][key] = [f(float(v)) for v in rms]
    return result
