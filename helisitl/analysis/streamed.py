"""The metrics of :func:`helisitl.analysis.metrics.compute`, from a run's series given block by block.

:class:`StreamedMetrics` takes the series of consecutive steps (the same keys as ``compute`` takes, each block's
rows in order) and returns what ``compute`` returns of the whole series, bit for bit, holding per step only the
three angles after ``settle`` as float32 (the spectral peak needs them whole: 12 bytes a step, ~11 MB a
simulated hour at 250 Hz) and otherwise a few numbers per metric. It needs the step counts up front (the whole
run's and those after ``settle``): the sums of squares are numpy's pairwise sums (:mod:`.pairwise`), whose
order depends on the count. Maxima, minima and counts do not depend on the order; convergence keeps the last
step above its tolerance; the HODO sums run row after row, as numpy reduces a 2-D array along its first axis.
"""

from __future__ import annotations

import numpy as np

from .metrics import AXES, DEG, STARTUP_S, _finite, dominant_oscillation
from .pairwise import PairwiseSum


class _Tail:
    """max |x| and the RMS of x over ``count`` values: ``_tail_stats`` of metrics, streamed."""

    def __init__(self, count: int):
        self.peak = None
        self.squares = PairwiseSum(count)

    def add(self, x: np.ndarray) -> None:
        if x.size:
            top = np.max(np.abs(x))
            self.peak = top if self.peak is None else np.maximum(self.peak, top)
        self.squares.add(x**2)

    def stats(self) -> dict:
        if self.squares.count == 0:
            return {"max_abs_error": None, "rms_error": None}
        return {"max_abs_error": _finite(float(self.peak)), "rms_error": _finite(float(np.sqrt(self.squares.mean())))}


class _Extreme:
    """A running max or min that, as numpy's, is NaN once a NaN has come."""

    def __init__(self, pick):
        self.pick, self.value = pick, None

    def add(self, x: np.ndarray) -> None:
        if x.size:
            top = np.max(x) if self.pick is np.maximum else np.min(x)
            self.value = top if self.value is None else self.pick(self.value, top)

    def result(self):
        return None if self.value is None else _finite(float(self.value))


class _Convergence:
    """``convergence_time`` of metrics: the time of the step after the last one with |err| >= tol."""

    def __init__(self, tol: float):
        self.tol = tol
        self.any_above = False
        self.after_last: float | None = None  # t of the step after the last above; None: none came yet
        self.waiting = False  # the last above ended a block: the next block's first step is the one after

    def add(self, t: np.ndarray, err: np.ndarray) -> None:
        if not t.size:
            return
        if self.waiting:
            self.after_last, self.waiting = float(t[0]), False
        above = np.nonzero(np.abs(err) >= self.tol)[0]
        if above.size:
            self.any_above = True
            last = above[-1]
            if last + 1 < t.size:
                self.after_last = float(t[last + 1])
            else:
                self.after_last, self.waiting = None, True

    def result(self) -> float | None:
        if not self.any_above:
            return 0.0
        return None if self.waiting else self.after_last


class _RowSums:
    """``np.sum(x, axis=0)`` of an (n, 3) array fed in blocks: numpy adds its rows one after the other."""

    def __init__(self):
        self.value = None

    def add(self, x: np.ndarray) -> None:
        if x.shape[0]:
            rows = x if self.value is None else np.vstack((self.value[None, :], x))
            self.value = np.add.reduce(rows, axis=0)


class StreamedMetrics:
    """Feed blocks of a run's series (:meth:`add`), then :meth:`result`: ``metrics.compute`` of them all.

    ``steps``: the run's steps in all; ``after``: those at or after ``settle`` (t >= settle)."""

    def __init__(self, steps: int, after: int, dt: float, *, settle: float = 10.0, tol_pos: float = 0.1,
                 tol_deg: float = 1.0, torque_max: float | None = None, lost: bool = False):  # fmt: skip
        self.steps, self.after, self.dt, self.settle = steps, after, float(dt), settle
        self.torque_max, self.lost = torque_max, lost
        self._seen = 0
        self._last_t = None
        self._tails = {(axis, key): _Tail(after) for axis in AXES
                       for key in ("error", "vs_spa", "vs_desired", "vs_delta3")}  # fmt: skip
        self._rates = {axis: PairwiseSum(after) for axis in AXES[3:]}
        self._torque = {axis: PairwiseSum(steps) for axis in AXES[3:]}
        self._at_limit = dict.fromkeys(AXES[3:], 0)
        self._at_limit_late = dict.fromkeys(AXES[3:], 0)
        self._convergence = {axis: _Convergence(tol_pos if i < 3 else tol_deg) for i, axis in enumerate(AXES)}
        self._outside = dict.fromkeys(AXES, 0)
        self._margin = {axis: _Extreme(np.minimum) for axis in AXES}
        self._position = [_Extreme(np.maximum) for _ in range(3)]
        self._thrust, self._torque_peak = _Extreme(np.maximum), _Extreme(np.maximum)
        self._hodo = {"d1": _RowSums(), "d2": _RowSums()}
        self._angles: dict[str, list] = {axis: [] for axis in AXES[3:]}

    def add(self, s: dict) -> None:
        t = np.asarray(s["t"], float)
        self._seen += t.size
        if self._seen > self.steps:
            raise ValueError(f"StreamedMetrics of {self.steps} steps was given {self._seen}")
        if t.size:
            self._last_t = t[-1]
        state, ref = np.asarray(s["state"], float), np.asarray(s["ref"], float)
        low, up = np.asarray(s["low"], float), np.asarray(s["up"], float)
        after = t >= self.settle
        torque = np.asarray(s["torque"], float)
        for i, axis in enumerate(AXES):
            scale = 1.0 if i < 3 else DEG
            err = (state[:, i] - ref[:, i]) * scale
            self._outside[axis] += int(np.count_nonzero((state[:, i] < low[:, i]) | (state[:, i] > up[:, i])))
            self._margin[axis].add(np.minimum(state[:, i] - low[:, i], up[:, i] - state[:, i]) * scale)
            self._tails[axis, "error"].add(err[after])
            self._convergence[axis].add(t, err)
            if i < 3:
                p = state[:, i]
                self._tails[axis, "vs_spa"].add((p - np.asarray(s["pos_c"], float)[:, i])[after])
                self._tails[axis, "vs_desired"].add((p - np.asarray(s["pos_d"], float)[:, i])[after])
                self._position[i].add(np.abs(p))
                continue
            k = i - 3
            self._tails[axis, "vs_delta3"].add(np.asarray(s["z3"], float)[after, k] * scale)
            self._rates[axis].add((np.asarray(s["rates"], float)[after, k] * DEG) ** 2)
            self._torque[axis].add(torque[:, k] ** 2)
            if self.torque_max:
                at_limit = np.abs(torque[:, k]) >= self.torque_max * (1.0 - 1e-6)
                self._at_limit[axis] += int(np.count_nonzero(at_limit))
                self._at_limit_late[axis] += int(np.count_nonzero(at_limit & (t >= STARTUP_S)))
            self._angles[axis].append(state[after, i].astype(np.float32))  # float32 values: exact
        self._thrust.add(np.asarray(s["thrust"], float))
        self._torque_peak.add(np.abs(torque))
        for key in ("d1", "d2"):
            diff = (np.asarray(s[f"{key}_hat"], float) - np.asarray(s[f"{key}_lumped"], float))[after]
            self._hodo[key].add(diff**2)

    def result(self) -> dict:
        if self._seen != self.steps:
            raise ValueError(f"StreamedMetrics of {self.steps} steps has {self._seen}")
        dt = self.dt
        result = {"duration_s": float(self._last_t + dt) if self.steps else 0.0, "lost": bool(self.lost)}
        for i, axis in enumerate(AXES):
            error = self._tails[axis, "error"].stats()
            entry = result[axis] = {
                **error,
                "convergence_time_s": self._convergence[axis].result(),
                "violation_time_s": float(self._outside[axis] * dt),
                "min_margin": self._margin[axis].result(),
            }
            if i < 3:
                entry["vs_spa"] = self._tails[axis, "vs_spa"].stats()
                entry["vs_desired"] = self._tails[axis, "vs_desired"].stats()
                continue
            scale = DEG
            entry["vs_delta3"] = self._tails[axis, "vs_delta3"].stats()
            rates = self._rates[axis]
            entry["rate_rms_deg_s"] = _finite(float(np.sqrt(rates.mean()))) if rates.count else None
            torque = self._torque[axis]
            entry["torque_rms_Nm"] = _finite(float(np.sqrt(torque.mean()))) if torque.count else None
            if self.torque_max:
                entry["torque_at_limit_s"] = float(self._at_limit[axis] * dt)
                entry["torque_at_limit_after_startup_s"] = float(self._at_limit_late[axis] * dt)
            pieces = self._angles[axis]
            angle = np.concatenate(pieces).astype(np.float64) * scale if pieces else np.empty(0)
            pieces.clear()
            peak = dominant_oscillation(angle, dt)
            entry["oscillation"] = ({"frequency_hz": peak[0], "amplitude_deg": _finite(peak[1])} if peak
                                    else {"frequency_hz": None, "amplitude_deg": None})  # fmt: skip
        result["max_abs_position_m"] = [p.result() if self.steps else None for p in self._position]
        result["max_thrust_N"] = self._thrust.result() if self.steps else None
        result["max_torque_Nm"] = self._torque_peak.result() if self.steps else None
        result["hodo_rms_error"] = {}
        for key in ("d1", "d2"):
            sums = self._hodo[key].value
            rms = np.sqrt(sums / self.after) if self.after else [float("nan")] * 3
            result["hodo_rms_error"][key] = [_finite(float(v)) for v in rms]
        return result
