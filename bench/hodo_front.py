"""The HODO d1 error against the position and attitude figures: the front of the Y-axis HODO-1 bandwidth.

    .venv/bin/python bench/hodo_front.py [--factors 1,0.5,0.35,0.25,0.2] [--seeds 1-4] [--duration 180]
                                         [--rate 250] [--jobs 1]

Only Y carries a large velocity diffusion (G_V = 0.1 cos(0.3 psi); X and Z about 0.006 or less), and the HODO
output D_hat = eta + k_1 V passes it straight through (relative degree 1): the estimate's noise grows with the
observer bandwidth while its lag on d1 grows as the bandwidth falls. Each candidate scales the Y roots of
HODO-1 by the factor c (``hodo_bw1 = [1, c, 1]``, autopilot/paper/hodo.py) and flies the paper scenario in process on
every seed; one row per candidate: the worst over the seeds of every issue-13 acceptance figure
(bench/acceptance13.py's columns), then PASS/FAIL per figure for each candidate.
"""

import argparse
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import acceptance13 as acc  # noqa: E402

from helisitl.run import inprocess, scenario  # noqa: E402
from helisitl.run.cli import parse_overrides, parse_seeds  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--factors", default="1,0.5,0.35,0.25,0.2", help="Y bandwidth factors c of HODO-1")
    ap.add_argument("--seeds", default="1-4")
    ap.add_argument("--duration", type=float, default=180.0)
    ap.add_argument("--rate", type=float, default=250.0, help="controller rate, Hz")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="other controller overrides")
    ap.add_argument("--jobs", type=int, default=1)
    a = ap.parse_args()
    base = parse_overrides(a.set)
    seeds = parse_seeds(a.seeds)
    inprocess.run(scenario.load(a.scenario), duration=0.01)  # compile once before forking
    cols = [c for c in acc.LIMITS if acc.LIMITS[c][1] is not None]
    print(f"{'c_Y':>6}" + "".join(f"{c:>11}" for c in cols) + "  failing")
    for factor in (float(f) for f in a.factors.split(",")):
        overrides = dict(base, hodo_bw1=[1.0, factor, 1.0])
        rows = acc.run_many(a.scenario, seeds, a.duration, overrides, a.rate, a.jobs)
        w = acc.worst(rows)
        ok = acc.passes(w)
        failing = ",".join(c for c in cols if not ok[c]) or "-"
        print(f"{factor:>6.3f}" + "".join(f"{w[c]:>11.4f}" for c in cols) + f"  {failing}", flush=True)


if __name__ == "__main__":
    main()
