"""Tune the cascaded PID baseline (autopilot/laws/pid.py) by the procedure of helisitl/run/tune.py and
print every candidate, the result and its figures over the tuning seeds and fresh seeds.

    .venv/bin/python bench/tune_pid.py [--scenario paper] [--duration 60] [--seeds 1-3]
                                       [--random 80] [--rounds 8] [--spread 4] [--rng-seed 2024]

The defaults are the run whose result is autopilot/laws/pid.py FIELDS (README, 'Controllers').
"""

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from helisitl.analysis import metrics  # noqa: E402
from helisitl.run import compare, scenario, tune  # noqa: E402
from helisitl.run.cli import parse_seeds  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--seeds", type=parse_seeds, default=[1, 2, 3])
    ap.add_argument("--random", type=int, default=80)
    ap.add_argument("--rounds", type=int, default=8)
    ap.add_argument("--spread", type=float, default=4.0)
    ap.add_argument("--rng-seed", type=int, default=2024)
    ap.add_argument("--check-seeds", type=parse_seeds, default=[4, 5, 6, 7])
    a = ap.parse_args()
    sc = scenario.load(a.scenario)
    t0 = time.time()
    count = [0]

    def report(stage, g, j):
        count[0] += 1
        print(f"{count[0]:4d} {stage:<24} J = {j:9.4f}  " + " ".join(f"{k[4:]}={v:.4g}" for k, v in g.items()),
              flush=True)  # fmt: skip

    best, best_j, history = tune.tune(sc, duration=a.duration, seeds=a.seeds, n_random=a.random, rounds=a.rounds,
                                      spread=a.spread, rng_seed=a.rng_seed, report=report)  # fmt: skip
    print(f"\n{len(history)} evaluations in {time.time() - t0:.0f} s (wall, shared machine)")
    print(f"start J = {history[0][2]:.4f}, tuned J = {best_j:.4f} (worst over seeds {a.seeds}, {a.duration:g} s)")
    print("tuned gains (autopilot/laws/pid.py FIELDS):")
    for k, v in best.items():
        print(f'    "{k}": {v:.4g},')
    variant = sc.with_controller("pid").with_gains(**best)
    for seed in a.check_seeds:
        from helisitl.run import inprocess

        m = metrics.compute(inprocess.series_from_runlog(inprocess.run(variant, duration=a.duration, seed=seed)))
        print(f"fresh seed {seed}: J = {compare.score(m):.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
