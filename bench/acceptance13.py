"""The controller's acceptance figures on many seeds: the paper scenario in process, one row per seed.

    .venv/bin/python bench/acceptance13.py [--seeds 1-27,42] [--duration 180] [--rate HZ] [--set k=v ...]

Per seed: position convergence, max/RMS |P - P_r| after 10 s, time outside any bound, peak thrust
(x true hover weight); phi/theta error against Omega_r after 10 s (max, RMS), roll/pitch rate RMS,
torque time at the limit after 0.5 s, closest approach to an angle bound, HODO d1 RMS error X/Y/Z,
the roll oscillation peak. Then the worst row and PASS/FAIL per acceptance item.
"""

import argparse
import os
import sys
from concurrent.futures import ProcessPoolExecutor

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from helisitl.analysis import metrics  # noqa: E402
from helisitl.run import inprocess, scenario  # noqa: E402
from helisitl.run.cli import parse_overrides, parse_seeds  # noqa: E402

# column: (worst is max or min, limit or None, format)
LIMITS = {
    "conv": (max, 1.5), "max_err": (max, 0.08), "rms_err": (max, 0.025), "violation": (max, 0.0),
    "thrust_x": (max, 3.0), "phi_max": (max, 2.5), "phi_rms": (max, 0.6), "theta_max": (max, 2.5),
    "theta_rms": (max, 0.6), "p_rms": (max, 8.0), "q_rms": (max, 8.0), "tq_limit": (max, 0.0),
    "ang_margin": (min, 1.0), "hodo_x": (max, 0.05), "hodo_y": (max, 0.05), "hodo_z": (max, 0.05),
    "phi_osc_hz": (max, None), "phi_osc_deg": (max, None),
}  # fmt: skip


def figures(m: dict, hover: float) -> dict:
    """The acceptance figures of one run's metrics."""
    conv = [m[a]["convergence_time_s"] for a in "XYZ"]
    inf = float("inf")
    return {
        "conv": max(c if c is not None else inf for c in conv),
        "max_err": max(m[a]["max_abs_error"] or inf for a in "XYZ"),
        "rms_err": max(m[a]["rms_error"] or inf for a in "XYZ"),
        "violation": sum(m[a]["violation_time_s"] for a in metrics.AXES),
        "thrust_x": (m["max_thrust_N"] or inf) / hover,
        "phi_max": m["phi"]["max_abs_error"] or inf, "phi_rms": m["phi"]["rms_error"] or inf,
        "theta_max": m["theta"]["max_abs_error"] or inf, "theta_rms": m["theta"]["rms_error"] or inf,
        "p_rms": m["phi"]["rate_rms_deg_s"] or inf, "q_rms": m["theta"]["rate_rms_deg_s"] or inf,
        "tq_limit": sum(m[a]["torque_at_limit_after_startup_s"] for a in ("phi", "theta", "psi")),
        "ang_margin": min(m[a]["min_margin"] if m[a]["min_margin"] is not None else -inf
                          for a in ("phi", "theta", "psi")),
        "hodo_x": m["hodo_rms_error"]["d1"][0] or inf, "hodo_y": m["hodo_rms_error"]["d1"][1] or inf,
        "hodo_z": m["hodo_rms_error"]["d1"][2] or inf,
        "phi_osc_hz": m["phi"]["oscillation"]["frequency_hz"] or 0.0,
        "phi_osc_deg": m["phi"]["oscillation"]["amplitude_deg"] or 0.0,
        "lost": m["lost"],
    }  # fmt: skip


def one(args):
    name, seed, duration, overrides, rate = args
    sc = scenario.load(name)
    if overrides:
        sc = sc.with_gains(**overrides)
    if rate:
        sc = sc.with_control_rate(rate)
    m = metrics.compute(inprocess.series_from_runlog(inprocess.run(sc, duration=duration, seed=seed)))
    return dict(seed=seed, **figures(m, sc.plant.mass * sc.plant.g))


def worst(rows: list[dict]) -> dict:
    w = {c: fn(r[c] for r in rows) for c, (fn, _lim) in LIMITS.items()}
    w["lost"] = any(r["lost"] for r in rows)
    return w


def passes(w: dict) -> dict:
    out = {}
    for c, (fn, lim) in LIMITS.items():
        if lim is not None:
            out[c] = w[c] >= lim if fn is min else w[c] <= lim
    return out


def run_many(name, seeds, duration, overrides, rate, jobs):
    todo = [(name, s, duration, overrides, rate) for s in seeds]
    if jobs == 1:
        return [one(j) for j in todo]
    with ProcessPoolExecutor(jobs) as pool:
        return list(pool.map(one, todo))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--seeds", default="1-27,42")
    ap.add_argument("--duration", type=float, default=180.0)
    ap.add_argument("--rate", type=float, default=None, help="controller rate, Hz (default: the scenario's)")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="controller overrides")
    ap.add_argument("--jobs", type=int, default=os.cpu_count())
    a = ap.parse_args()
    overrides = parse_overrides(a.set)
    inprocess.run(scenario.load(a.scenario), duration=0.01)  # compile once before forking
    rows = run_many(a.scenario, parse_seeds(a.seeds), a.duration, overrides, a.rate, a.jobs)
    cols = list(LIMITS)
    print(f"{'seed':>5}" + "".join(f"{c:>12}" for c in cols) + f"{'lost':>6}")
    for r in rows:
        print(f"{r['seed']:>5}" + "".join(f"{r[c]:>12.4f}" for c in cols) + f"{str(r['lost']):>6}")
    w = worst(rows)
    print(f"{'worst':>5}" + "".join(f"{w[c]:>12.4f}" for c in cols) + f"{str(w['lost']):>6}")
    ok = passes(w)
    print(f"{'pass':>5}" + "".join(f"{('-' if c not in ok else ('ok' if ok[c] else 'FAIL')):>12}" for c in cols))


if __name__ == "__main__":
    main()
