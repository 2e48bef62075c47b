"""Reproducible tuning of the controller's shipped gains: a seeded random search, several noise seeds per
candidate, a multi-objective score, and the Pareto front of convergence time against roll oscillation.

    .venv/bin/python bench/tune.py [--candidates 200] [--search-seed 13] [--seeds 1,4,7] [--duration 30]
                                   [--base k=v ...] [--jobs 2] [--json OUT]

Each candidate draws every tuned parameter log-uniformly within its range (RANGES) around the shipped
scenario plus ``--base``; the random search is seeded (``--search-seed``) so the same command gives the
same candidates. A candidate is flown on every noise seed of ``--seeds`` (the paper scenario, in process,
from t = 0, so the start-up counts) and scored by its worst seed:

    feasible  = 0 s outside every bound, peak thrust <= 3 hover weights, max |P - P_r| after 10 s
                <= 0.08 m, RMS <= 0.025 m, no torque at its limit after 0.5 s, angle margin >= 1 deg
    objectives (minimised): X/Y/Z convergence time (s), phi error against Omega_r RMS after 10 s (deg)
    score     = sum of the acceptance-normalised excesses (a single ranking for the log; the front is
                what to choose from)

Prints every feasible non-dominated candidate (the Pareto front of convergence vs roll oscillation),
with its figures, then the best-scored candidate as ``--set`` arguments.
"""

import argparse
import json
import math
import os
import sys
from concurrent.futures import ProcessPoolExecutor

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from acceptance13 import figures  # noqa: E402

from helisitl.analysis import metrics  # noqa: E402
from helisitl.run import inprocess, scenario  # noqa: E402
from helisitl.run.cli import parse_overrides, parse_seeds  # noqa: E402

RANGES = {  # parameter: (low, high), drawn log-uniformly
    "h11": (0.1, 0.8), "h12": (1.0, 3.0), "h21": (0.05, 0.5), "h22": (1.0, 3.0),
    "sig_layer1": (0.05, 0.5), "sig_layer2": (0.02, 0.3),
    "gamma2": (10.0, 40.0), "gamma3": (30.0, 80.0), "dsc_att_sigma1": (30.0, 120.0),
    "h32": (10.0, 30.0), "h42": (4.0, 30.0), "cf4_rate_max": (6.0, 20.0),
    "hodo_filter1": (0.5, 8.0), "h31": (0.05, 0.5), "gamma4": (80.0, 250.0), "nu4": (0.2, 1.0),
    "k_rho1": (1.5, 4.0), "dsc_att_sigma2": (50.0, 300.0),
}  # fmt: skip
NORM = {
    "conv": 1.5,
    "phi_rms": 0.6,
    "phi_max": 2.5,
    "theta_rms": 0.6,
    "theta_max": 2.5,
    "p_rms": 8.0,
    "q_rms": 8.0,
}  # fmt: skip  (HODO Y: a noise floor of about 0.07 m/s^2, README R2; not tuned)


def feasible(w: dict) -> bool:
    return (not w["lost"] and w["violation"] == 0.0 and w["thrust_x"] <= 3.0 and w["max_err"] <= 0.08
            and w["rms_err"] <= 0.025 and w["tq_limit"] == 0.0 and w["ang_margin"] >= 1.0)  # fmt: skip


def score(w: dict) -> float:
    return (sum(max(0.0, w[k] / v - 1.0) for k, v in NORM.items()) + 0.1 * w["phi_rms"] / NORM["phi_rms"]
            + 0.1 * w["p_rms"] / NORM["p_rms"])  # fmt: skip


def evaluate(args):
    overrides, seeds, duration, rate = args
    rows = []
    for seed in seeds:
        try:  # a gain set whose filters diverge at the rate is refused (ScenarioError, a ValueError)
            sc = scenario.load("paper").with_gains(**overrides)
            if rate:
                sc = sc.with_control_rate(rate)
            m = metrics.compute(inprocess.series_from_runlog(inprocess.run(sc, duration=duration, seed=seed)))
            rows.append(figures(m, sc.plant.mass * sc.plant.g))
        except (ValueError, FloatingPointError):
            return None
    w = {k: (min if k == "ang_margin" else max)(r[k] for r in rows) for k in rows[0] if k != "lost"}
    w["lost"] = any(r["lost"] for r in rows)
    return w


def candidates(n: int, search_seed: int, base: dict, spread: float | None) -> list[dict]:
    """Candidate 0 is the base; the others draw every RANGES parameter log-uniformly over its range, or with
    ``spread`` within [base / spread, base * spread] (clipped to the range) around the base's value."""
    rng = np.random.default_rng(search_seed)
    defaults = scenario.load("paper").gains
    out = [dict(base)]
    for _ in range(n - 1):
        c = dict(base)
        for key, (lo, hi) in RANGES.items():
            if spread:
                centre = float(base.get(key, getattr(defaults, key)))
                if centre <= 0.0:
                    centre = math.sqrt(lo * hi)
                lo, hi = max(lo, centre / spread), min(hi, centre * spread)
            c[key] = float(round(math.exp(rng.uniform(math.log(lo), math.log(hi))), 4))
        out.append(c)
    return out


def pareto(points: list[tuple[float, float, int]]) -> list[int]:
    """Indices of the non-dominated points (both coordinates minimised)."""
    front, best = [], math.inf
    for _x, y, i in sorted(points):
        if y < best:
            front.append(i)
            best = y
    return front


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--candidates", type=int, default=200)
    ap.add_argument("--search-seed", type=int, default=13)
    ap.add_argument("--seeds", default="1,4,7")
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--rate", type=float, default=None, help="controller rate, Hz")
    ap.add_argument("--base", nargs="*", default=[], metavar="KEY=VALUE")
    ap.add_argument("--spread", type=float, default=None, help="search within base/F .. base*F")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--json", help="write every candidate with its figures here")
    a = ap.parse_args()
    base = parse_overrides(a.base)
    inprocess.run(scenario.load("paper"), duration=0.01)  # compile before forking
    cands = candidates(a.candidates, a.search_seed, base, a.spread)
    seeds = parse_seeds(a.seeds)
    with ProcessPoolExecutor(a.jobs) as pool:
        results = list(pool.map(evaluate, [(c, seeds, a.duration, a.rate) for c in cands], chunksize=2))
    ok = [i for i, w in enumerate(results) if w is not None and feasible(w)]
    print(f"{len(cands)} candidates, {len(ok)} feasible (seeds {a.seeds}, {a.duration:g} s, search seed "
          f"{a.search_seed})")  # fmt: skip
    front = pareto([(results[i]["conv"], results[i]["phi_rms"], i) for i in ok])
    cols = ("conv", "phi_rms", "phi_max", "theta_rms", "p_rms", "q_rms", "max_err", "ang_margin", "thrust_x",
            "hodo_y", "phi_osc_hz", "phi_osc_deg")  # fmt: skip
    print("Pareto front (convergence time vs phi error RMS), feasible candidates:")
    print(f"{'cand':>5}" + "".join(f"{c:>11}" for c in cols) + f"{'score':>8}")
    for i in front:
        w = results[i]
        print(f"{i:>5}" + "".join(f"{w[c]:>11.3f}" for c in cols) + f"{score(results[i]):>8.3f}")
    if ok:
        best = min(ok, key=lambda i: score(results[i]))
        print(f"best score: candidate {best} ({score(results[best]):.3f}):")
        print("  --set " + " ".join(f"{k}={v}" for k, v in cands[best].items()))
        for i in front:
            print(f"  front {i}: " + " ".join(f"{k}={v}" for k, v in cands[i].items() if k in RANGES))
    if a.json:
        with open(a.json, "w") as f:
            json.dump([{"candidate": c, "figures": w} for c, w in zip(cands, results, strict=True)], f, indent=1)


if __name__ == "__main__":
    main()
