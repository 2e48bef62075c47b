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

Diagnostics of the attitude loop (keys beside the contract's, which keep their meaning):
per position axis ``vs_spa`` and ``vs_desired`` {max_abs_error, rms_error} (P - P_c and
P - P_d after ``settle``); per angle ``vs_delta3`` {max_abs_error, rms_error} (Omega - delta3 = z3,
what the attitude loop is given, after ``settle``), ``rate_rms_deg_s`` (RMS of the body rate
p, q, r after ``settle``), ``torque_rms_Nm``, ``torque_at_limit_s`` and
``torque_at_limit_after_startup_s`` (time with |Sigma| at the actuator limit, whole run and after
``startup`` s = 0.5 s) and ``oscillation`` {frequency_hz, amplitude_deg} (the dominant spectral
peak of the angle after ``settle``, above ``OSC_FMIN_HZ``; see :func:`dominant_oscillation`).
"""

from __future__ import annotations

import math

import numpy as np

AXES = ("X", "Y", "Z", "phi", "theta", "psi")
DEG = 180.0 / math.pi
OSC_FMIN_HZ = 0.2  # the trajectory, bounds and disturbances are all below 0.12 Hz: a peak above is an oscillation
STARTUP_S = 0.5  # torque at its limit is tolerated this long after t = 0 (the start-up transient)


def convergence_time(t: np.ndarray, err: np.ndarray, tol: float) -> float | None:
    """First time after which |err| < tol for good; None if it is still >= tol at the end."""
    above = np.nonzero(np.abs(err) >= tol)[0]
    if above.size == 0:
        return 0.0
    last = above[-1]
    return None if last + 1 >= t.size else float(t[last + 1])


def dominant_oscillation(x: np.ndarray, dt: float, fmin: float = OSC_FMIN_HZ) -> tuple[float, float] | None:
    """(frequency Hz, amplitude) of the largest spectral peak of ``x`` above ``fmin``.

    Hann-windowed periodogram of the mean-removed signal; the frequency is the power-weighted centre of the
    peak's main lobe (bins k-2..k+2) and the amplitude follows from the lobe's power by Parseval, so a
    sinusoid A sin(2 pi f t) gives (f, A) without the window's scalloping loss. None if too short."""
    x = np.asarray(x, float)
    n = x.size
    if n < 16 or not np.all(np.isfinite(x)):
        return None
    w = np.hanning(n)
    spec = np.abs(np.fft.rfft((x - x.mean()) * w)) ** 2
    freq = np.fft.rfftfreq(n, dt)
    band = np.nonzero(freq >= fmin)[0]
    if band.size == 0:
        return None
    k = int(band[np.argmax(spec[band])])
    lobe = slice(max(k - 2, 1), min(k + 3, spec.size))
    power = spec[lobe]
    if power.sum() <= 0.0:
        return (float(freq[k]), 0.0)
    centre = float(np.sum(freq[lobe] * power) / power.sum())
    amplitude = math.sqrt(4.0 * power.sum() / (n * np.sum(w**2)))
    return centre, amplitude


def spectrum(x: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(frequencies Hz, amplitude spectrum) of ``x``, Hann window, scaled so a sinusoid's peak reads its
    amplitude (up to the window's scalloping loss): what ``heli-log plot`` draws."""
    x = np.asarray(x, float)
    w = np.hanning(x.size)
    amp = 2.0 * np.abs(np.fft.rfft((x - x.mean()) * w)) / max(np.sum(w), 1e-12)
    return np.fft.rfftfreq(x.size, dt), amp


def _tail_stats(err: np.ndarray) -> dict:
    if err.size == 0:
        return {"max_abs_error": None, "rms_error": None}
    return {"max_abs_error": _finite(float(np.max(np.abs(err)))), "rms_error": _finite(float(np.sqrt(np.mean(err**2))))}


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
        _detail_axis(result[axis], s, i, after, dt, scale)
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


def _detail_axis(entry: dict, s: dict, i: int, after: np.ndarray, dt: float, scale: float) -> None:
    """What one axis's tracking hides: the position against the SPA output and the desired path, the angle
    against delta3, rates, torque use and the dominant oscillation, from the series that carry them (older
    callers may lack some)."""
    t = np.asarray(s["t"], float)
    if i < 3:
        p = np.asarray(s["state"], float)[:, i]
        for key, name in (("pos_c", "vs_spa"), ("pos_d", "vs_desired")):
            if key in s:
                entry[name] = _tail_stats((p - np.asarray(s[key], float)[:, i])[after])
        return
    k = i - 3
    if "z3" in s:
        entry["vs_delta3"] = _tail_stats(np.asarray(s["z3"], float)[after, k] * scale)
    if "rates" in s:
        rate = np.asarray(s["rates"], float)[after, k] * DEG
        entry["rate_rms_deg_s"] = _finite(float(np.sqrt(np.mean(rate**2)))) if rate.size else None
    torque = np.asarray(s["torque"], float)[:, k]
    entry["torque_rms_Nm"] = _finite(float(np.sqrt(np.mean(torque**2)))) if torque.size else None
    limit = s.get("torque_max") or s.get("torque_fullscale")
    if limit:
        at_limit = np.abs(torque) >= limit * (1.0 - 1e-6)
        entry["torque_at_limit_s"] = float(np.count_nonzero(at_limit) * dt)
        entry["torque_at_limit_after_startup_s"] = float(np.count_nonzero(at_limit & (t >= STARTUP_S)) * dt)
    angle = np.asarray(s["state"], float)[after, i] * scale
    peak = dominant_oscillation(angle, dt)
    entry["oscillation"] = ({"frequency_hz": peak[0], "amplitude_deg": _finite(peak[1])} if peak
                            else {"frequency_hz": None, "amplitude_deg": None})  # fmt: skip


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
    if "rate_rms_deg_s" in m["phi"]:  # the attitude loop seen from inside
        lines.append(f"{'angle':<7}{'vs d3 max':>10}{'vs d3 rms':>10}{'rate rms':>10}{'torque rms':>11}"
                     f"{'at limit':>9}{'>0.5 s':>8}{'osc Hz':>8}{'osc amp':>8}  deg, deg/s, N m, s")  # fmt: skip
        for axis in ("phi", "theta", "psi"):
            a = m[axis]
            osc = a["oscillation"]
            lines.append(
                f"{axis:<7}{_fmt(a['vs_delta3']['max_abs_error'], 10, 3)}"
                f"{_fmt(a['vs_delta3']['rms_error'], 10, 3)}{_fmt(a['rate_rms_deg_s'], 10, 2)}"
                f"{_fmt(a['torque_rms_Nm'], 11, 0)}{a.get('torque_at_limit_s', 0.0):>9.3f}"
                f"{a.get('torque_at_limit_after_startup_s', 0.0):>8.3f}{_fmt(osc['frequency_hz'], 8, 2)}"
                f"{_fmt(osc['amplitude_deg'], 8, 3)}"
            )  # fmt: skip
        lines.append("position max|P - P_c| " + ",".join(_fmt(m[a]["vs_spa"]["max_abs_error"], 7, 3)
                                                         for a in ("X", "Y", "Z"))
                     + " m; max|P - P_d| " + ",".join(_fmt(m[a]["vs_desired"]["max_abs_error"], 7, 3)
                                                     for a in ("X", "Y", "Z")) + " m (after 10 s)")  # fmt: skip
    d1, d2 = m["hodo_rms_error"]["d1"], m["hodo_rms_error"]["d2"]
    lines.append(f"peak thrust {m['max_thrust_N']:.0f} N, peak torque {m['max_torque_Nm']:.0f} N m, "
                 f"duration {m['duration_s']:.3f} s{', VEHICLE LOST' if m['lost'] else ''}")  # fmt: skip
    lines.append("HODO rms error d1 " + ",".join(_fmt(v, 8, 4) for v in d1) + " m/s^2; d2 "
                 + ",".join(_fmt(v, 8, 4) for v in d2) + " rad/s^2")  # fmt: skip
    return "\n".join(lines)
