"""Acceptance over many noise seeds: the paper scenario, in-process, one row per seed.

    .venv/bin/python bench/seeds.py [--seeds 1-28] [--duration 180] [--set k=v ...]

Prints, per seed, convergence time and post-settle max/RMS error per position axis, the total
violation time, the closest approach to any bound, the thrust peak (x hover weight) and the
HODO RMS errors on X and Z; then the worst value of each column.
"""

import argparse
import os
import sys
from concurrent.futures import ProcessPoolExecutor

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from helisitl.analysis import metrics  # noqa: E402
from helisitl.run import inprocess, scenario  # noqa: E402
from helisitl.run.cli import parse_overrides, parse_seeds  # noqa: E402


def one(args):
    name, seed, duration, overrides = args
    sc = scenario.load(name)
    if overrides:
        sc = sc.with_gains(**overrides)
    m = metrics.compute(inprocess.series_from_runlog(inprocess.run(sc, duration=duration, seed=seed)))
    hover = sc.plant.mass * sc.plant.g
    conv = [m[a]["convergence_time_s"] for a in "XYZ"]
    return {
        "seed": seed,
        "conv": max(c if c is not None else float("inf") for c in conv),
        "max_err": max(m[a]["max_abs_error"] for a in "XYZ"),
        "rms_err": max(m[a]["rms_error"] for a in "XYZ"),
        "violation": sum(m[a]["violation_time_s"] for a in metrics.AXES),
        "min_margin_m": min(m[a]["min_margin"] for a in "XYZ"),
        "min_margin_deg": min(m[a]["min_margin"] for a in ("phi", "theta", "psi")),
        "thrust_x": m["max_thrust_N"] / hover,
        "hodo_x": m["hodo_rms_error"]["d1"][0],
        "hodo_z": m["hodo_rms_error"]["d1"][2],
        "lost": m["lost"],
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--seeds", default="1-28")
    ap.add_argument("--duration", type=float, default=180.0)
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="controller overrides")
    ap.add_argument("--jobs", type=int, default=os.cpu_count())
    a = ap.parse_args()
    overrides = parse_overrides(a.set)
    inprocess.run(scenario.load(a.scenario), duration=0.01)  # compile once before forking
    jobs = [(a.scenario, s, a.duration, overrides) for s in parse_seeds(a.seeds)]
    with ProcessPoolExecutor(a.jobs) as pool:
        rows = list(pool.map(one, jobs))
    cols = ["conv", "max_err", "rms_err", "violation", "min_margin_m", "min_margin_deg", "thrust_x", "hodo_x",
            "hodo_z"]  # fmt: skip
    print(f"{'seed':>5}" + "".join(f"{c:>15}" for c in cols) + f"{'lost':>6}")
    for r in rows:
        print(f"{r['seed']:>5}" + "".join(f"{r[c]:>15.4f}" for c in cols) + f"{str(r['lost']):>6}")
    worst = {c: (min if c.startswith("min_") else max)(r[c] for r in rows) for c in cols}
    print(f"{'worst':>5}" + "".join(f"{worst[c]:>15.4f}" for c in cols) + f"{str(any(r['lost'] for r in rows)):>6}")


if __name__ == "__main__":
    main()
