"""``heli-sitl montecarlo``: the paper's "fixed-time stable in probability" measured over many runs.

Each run is the in-process closed loop of :mod:`helisitl.run.inprocess` with its own noise seed and,
optionally, uncertain parameters drawn uniformly per run (``--vary KEY=LOW:HIGH``, keys in
:data:`VARY_KEYS`) from a generator seeded by the run's seed, so a run is a pure function of
(scenario, controller, duration, vary ranges, seed): the same in one process or on J workers,
locally or on a Dask cluster, and replayable with ``heli-sitl run --in-process --seed N --vary ...``.

The per-run metrics are ``metrics.compute``'s, gathered inside the compiled loop
(:mod:`helisitl.run.online_metrics`: no per-step log). The batch summary gives per axis the
probability that the state left its bound at least once, with a 95 % Wilson interval, the
median / p95 / max of the max error, convergence time and minimum margin, and the worst seeds.
A run that diverges (NaN, or the vehicle lost) is counted, reported and counted as a violation on
every axis; a run that raises is counted as failed; neither stops the batch.
"""

from __future__ import annotations

import math
import os
import shlex
from dataclasses import dataclass

import numpy as np

from helisitl.analysis import metrics, online_metrics
from helisitl.core.ctrl_layout import OUT_SIZE
from helisitl.run import inprocess
from helisitl.run import scenario as scenario_mod
from helisitl.run.options import ABLATIONS
from simulator.dynamics import STATE_SIZE

# --controller names: the --ablations variants of heli-sitl run
CONTROLLERS = {"proposed": "proposed", "no_fls": "without FLS", "no_hodo": "without HODO", "no_spa": "without SPA"}
VARY_KEYS = {
    "mass_factor": "true mass = factor x the controller's nominal mass (the paper: 1.1, E22)",
    "inertia_factor": "true jx, jy, jz = factor x nominal (one draw for all three; the paper: 1.1)",
    "d1_scale": "factor on the external force disturbance d1 (constant and amplitudes)",
    "d2_scale": "factor on the external torque disturbance d2",
    "gv_scale": "factor on the diffusion amplitudes of G_V (a, b, e)",
    "gmu_scale": "factor on the diffusion amplitudes of G_mu (a, b)",
    "offset_X": "initial X offset from the scenario's start, m",
    "offset_Y": "initial Y offset, m",
    "offset_Z": "initial Z offset, m",
}
VARY_STREAM = 0x4D43  # second word of the parameter generator's seed: independent of the noise stream
Z95 = 1.959963984540054


class MonteCarloError(ValueError):
    """A bad montecarlo argument; the message says which."""


def parse_vary(items: list[str]) -> dict[str, tuple[float, float]]:
    """['mass_factor=0.9:1.1'] -> {'mass_factor': (0.9, 1.1)}; unknown keys and bad ranges raise."""
    out = {}
    for item in items:
        key, sep, rng = item.partition("=")
        key = key.strip()
        lo, sep2, hi = rng.partition(":")
        if not sep or not sep2:
            raise MonteCarloError(f"--vary expects KEY=LOW:HIGH, got {item!r}")
        if key not in VARY_KEYS:
            raise MonteCarloError(f"--vary: unknown key {key!r} (known: {', '.join(VARY_KEYS)})")
        try:
            low, high = float(lo), float(hi)
        except ValueError:
            raise MonteCarloError(f"--vary {key}: LOW and HIGH must be numbers, got {rng!r}") from None
        if not (math.isfinite(low) and math.isfinite(high)) or low > high:
            raise MonteCarloError(f"--vary {key}: need finite LOW <= HIGH, got {rng!r}")
        if key.endswith(("_factor",)) and low <= 0:
            raise MonteCarloError(f"--vary {key}: a mass or inertia factor must be positive, got {low}")
        out[key] = (low, high)
    return out


def draw(seed: int, vary: dict[str, tuple[float, float]]) -> dict[str, float]:
    """The uncertain parameters of run ``seed``: uniform in each range, keys in sorted order."""
    rng = np.random.default_rng([seed, VARY_STREAM])
    return {key: float(rng.uniform(*vary[key])) for key in sorted(vary)}


def perturbed(sc, values: dict[str, float]):
    """A copy of scenario ``sc`` whose true plant / start / disturbances carry ``values``."""
    if not values:
        return sc
    p = sc.plant
    changes = {}
    if "mass_factor" in values:
        changes["mass"] = p.mass_nominal * values["mass_factor"]
    if "inertia_factor" in values:
        k = values["inertia_factor"]
        changes.update(jx=p.jx_nominal * k, jy=p.jy_nominal * k, jz=p.jz_nominal * k)
    for key, amp in (("d1", (0, 2, 5, 8)), ("d2", (0, 2, 5, 8)), ("gv", (0, 1, 3)), ("gmu", (0, 1))):
        if f"{key}_scale" in values:
            arr = np.array(getattr(p, key), float)
            arr[..., list(amp)] *= values[f"{key}_scale"]
            changes[key] = arr
    copy = scenario_mod.Scenario(**{f: getattr(sc, f) for f in sc.__dataclass_fields__})
    copy.plant = p._replace(**changes)
    copy.x0 = sc.x0.copy()
    for i, axis in enumerate("XYZ"):
        copy.x0[i] += values.get(f"offset_{axis}", 0.0)
    return copy


@dataclass(frozen=True)
class Spec:
    """Everything a run depends on besides its seed (picklable: sent to every worker)."""

    raw: dict  # the scenario file's data
    source: str
    duration: float
    controller: str = "proposed"
    vary: tuple = ()  # ((key, low, high), ...)
    settle: float = 10.0

    def scenario(self):
        sc = scenario_mod.from_dict(self.raw, self.source)
        if self.controller not in CONTROLLERS:  # a user's controller (autopilot.plugins)
            return sc.with_controller(self.controller)
        overrides = ABLATIONS[CONTROLLERS[self.controller]]
        return sc.with_gains(**overrides) if overrides else sc

    def vary_dict(self):
        return {k: (lo, hi) for k, lo, hi in self.vary}

    def replay_command(self, seed: int, scenario_arg: str) -> str:
        parts = ["heli-sitl", "run", "--scenario", scenario_arg, "--in-process", "--seed", str(seed),
                 "--duration", repr(self.duration)]  # fmt: skip
        if self.controller not in CONTROLLERS:
            parts += ["--controller", self.controller]
        for key, value in ABLATIONS.get(CONTROLLERS.get(self.controller), {}).items():
            parts += ["--set", f"{key}={str(value).lower()}"]
        for key, lo, hi in self.vary:
            parts += ["--vary", f"{key}={lo!r}:{hi!r}"]
        parts += ["--metrics-json", f"seed-{seed}.json"]
        return shlex.join(parts)


class Runner:
    """One spec in one process: the scenario parsed once, scratch arrays reused from seed to seed."""

    def __init__(self, spec: Spec):
        self.spec = spec
        self.base = spec.scenario()
        self.n = int(round(spec.duration / self.base.dt))  # plant steps, as inprocess.run
        self.every = self.base.control_every
        frames = -(-self.n // self.every)  # the in-process log's rows: one per control frame
        self.table = self.base.reference_table()
        self.draws = np.empty((self.n, 6))
        self.err = np.empty((frames, online_metrics.SCRATCH_WIDTH))
        self.hodo = np.empty((frames, online_metrics.SCRATCH_WIDTH))
        self.no_log = (np.zeros((0, STATE_SIZE), np.float32), np.zeros((0, OUT_SIZE), np.float32),
                       np.zeros((0, 12), np.float32), np.zeros((0, 4), np.float32))  # fmt: skip

    def run(self, seed: int) -> dict:
        """The result record of one seed; never raises (a failure is a record too)."""
        values = draw(seed, self.spec.vary_dict())
        try:
            sc = perturbed(self.base, values)
            np.random.default_rng(seed).standard_normal(out=self.draws)  # = inprocess.noise(seed, n)
            acc = online_metrics.new_accumulator()
            x = sc.x0.copy()
            if self.base.controller_name not in CONTROLLERS:
                return self._run_user(seed, sc, values, acc)
            reached = inprocess.closed_loop(0, self.n, x, inprocess.new_buffers(), sc.dt_us, self.every, self.table,
                                            sc.gains, sc.plant, self.draws, *self.no_log,
                                            (acc, self.err, self.hodo))  # fmt: skip
            rows = -(-reached // self.every)  # frames flown, as inprocess.run's RunLog
            m = online_metrics.finish(acc, self.err, self.hodo, rows, sc.control_dt_us, sc.control_dt_us * 1e-6,
                                      reached < self.n, settle=self.spec.settle)  # fmt: skip
        except Exception as exc:  # noqa: BLE001 - one bad run must not stop the batch
            return {"seed": seed, "params": values, "error": f"{type(exc).__name__}: {exc}", "steps": 0}
        return {"seed": seed, "params": values, "metrics": m, "steps": reached}

    def _run_user(self, seed: int, sc, values: dict, acc) -> dict:
        """A user's controller: its in-process loop (helisitl.run.inprocess_user), scored frame by frame."""
        log = inprocess.run(sc, duration=self.spec.duration, seed=seed)
        rows = log.t.shape[0]
        for j in range(rows):
            online_metrics.record(j, log.meas[j].astype(np.float64), log.out[j].astype(np.float64),
                                  log.truth[j].astype(np.float64), log.cmd[j].astype(np.float64), acc, self.err,
                                  self.hodo)  # fmt: skip
        m = online_metrics.finish(acc, self.err, self.hodo, rows, sc.control_dt_us, sc.control_dt_us * 1e-6,
                                  log.lost, settle=self.spec.settle)  # fmt: skip
        return {"seed": seed, "params": values, "metrics": m, "steps": rows * self.every}


_RUNNERS: dict[int, Runner] = {}


def run_seed(spec: Spec, seed: int) -> dict:
    """Module-level entry for worker processes (local pool or Dask): one Runner per spec."""
    key = hash((spec.source, spec.duration, spec.controller, spec.vary, spec.settle, repr(spec.raw)))
    runner = _RUNNERS.get(key)
    if runner is None:
        _RUNNERS.clear()
        runner = _RUNNERS[key] = Runner(spec)
    return runner.run(seed)


# -- statistics ------------------------------------------------------------------------------


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion k/n (95 % for the default z)."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (0.0 if k == 0 else max(0.0, centre - half), 1.0 if k == n else min(1.0, centre + half))


def diverged(rec: dict) -> bool:
    """Lost vehicle or a NaN in the run (a max or min over every step came out non-finite)."""
    m = rec["metrics"]
    if m["lost"]:
        return True
    return (any(m[a]["min_margin"] is None for a in metrics.AXES) or None in m["max_abs_position_m"]
            or m["max_thrust_N"] is None)  # fmt: skip


def violated(rec: dict, axis: str) -> bool:
    """The state left its bound on ``axis`` at least once (a diverged run counts on every axis)."""
    a = rec["metrics"][axis]
    return diverged(rec) or a["violation_time_s"] > 0.0 or a["min_margin"] < 0.0


def _stats(values, low_is_bad=False) -> dict:
    v = np.array([x for x in values if x is not None and math.isfinite(x)], float)
    out = {"n": int(v.size), "missing": int(len(values) - v.size)}
    if v.size:
        out.update(median=float(np.median(v)), p95=float(np.percentile(v, 95)), max=float(np.max(v)))
        if low_is_bad:
            out.update(p5=float(np.percentile(v, 5)), min=float(np.min(v)))
    return out


def severity(rec: dict) -> tuple:
    """Sort key, worst first: failed, diverged, total time outside, then the smallest margin of any axis
    (as reported: m for positions, deg for angles)."""
    if "error" in rec:
        return (0, 0.0, 0.0)
    m = rec["metrics"]
    outside = sum(m[a]["violation_time_s"] for a in metrics.AXES)
    margins = [m[a]["min_margin"] for a in metrics.AXES]
    worst_margin = min((x for x in margins if x is not None), default=-math.inf)
    return (1 if diverged(rec) else 2, -outside, worst_margin)


def summarise(records: list[dict], spec: Spec, scenario_arg: str, requested: int, worst: int = 5) -> dict:
    """The batch summary (JSON-ready) of the finished runs ``records``."""
    records = sorted(records, key=lambda r: r["seed"])
    ok = [r for r in records if "error" not in r]
    failed = [r for r in records if "error" in r]
    div = [r for r in ok if diverged(r)]
    summary = {
        "scenario": spec.raw.get("run", {}).get("name", scenario_arg), "controller": spec.controller,
        "duration_s": spec.duration, "vary": {k: [lo, hi] for k, lo, hi in spec.vary},
        "runs_requested": requested, "runs_finished": len(records), "runs_scored": len(ok),
        "failed": [{"seed": r["seed"], "error": r["error"]} for r in failed],
        "diverged": [r["seed"] for r in div], "interval": "Wilson score, 95 %",
        "axes": {},
    }  # fmt: skip
    n = len(ok)
    any_k = sum(1 for r in ok if any(violated(r, a) for a in metrics.AXES))
    summary["any_axis"] = {"violations": any_k, "p": any_k / n if n else None, "ci95": wilson(any_k, n)}
    for axis in metrics.AXES:
        k = sum(1 for r in ok if violated(r, axis))
        col = [r["metrics"][axis] for r in ok]
        summary["axes"][axis] = {
            "unit": "m" if axis in "XYZ" else "deg",
            "violations": k, "p_violation": k / n if n else None, "ci95": wilson(k, n),
            "max_abs_error": _stats([c["max_abs_error"] for c in col]),
            "convergence_time_s": _stats([c["convergence_time_s"] for c in col]),
            "never_converged": sum(1 for c in col if c["convergence_time_s"] is None),
            "min_margin": _stats([c["min_margin"] for c in col], low_is_bad=True),
        }  # fmt: skip
    ranked = sorted(records, key=severity)[:worst]
    summary["worst"] = [_worst_entry(r, spec, scenario_arg) for r in ranked]
    summary["steps"] = int(sum(r["steps"] for r in records))
    return summary


def _worst_entry(rec, spec, scenario_arg):
    entry = {"seed": rec["seed"], "params": rec["params"], "replay": spec.replay_command(rec["seed"], scenario_arg)}
    if "error" in rec:
        entry["error"] = rec["error"]
        return entry
    m = rec["metrics"]
    entry.update(lost=m["lost"], diverged=diverged(rec),
                 violation_time_s={a: m[a]["violation_time_s"] for a in metrics.AXES},
                 min_margin={a: m[a]["min_margin"] for a in metrics.AXES},
                 max_abs_error={a: m[a]["max_abs_error"] for a in metrics.AXES}, metrics=m)  # fmt: skip
    return entry


def default_jobs() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1
