"""The PID tuning procedure: seeded, deterministic, on the comparison's objective.

    start     a textbook cascade (``START``): each loop about 3-5x slower than the one inside it
              (rate 20 rad/s, attitude 6, velocity 2, position 1; integral corners a quarter of
              the proportional bandwidth), not tuned on the scenario
    stage 1   ``n_random`` candidates drawn log-uniformly within x/÷ ``spread`` of START per gain
              (numpy default_rng(``rng_seed``)); keep the best
    stage 2   coordinate descent: per round, every gain in turn is multiplied by ``step`` and by
              1/``step``; a change is kept when it lowers the objective; at most ``rounds`` rounds,
              fewer when a whole round improves nothing

Objective: the worst over ``seeds`` of :func:`helisitl.run.compare.score` on the first
``duration`` s of the scenario (the same settle time and tolerances as every report). The
limits (velocity, acceleration, rate, integrator clamps, derivative filter) are physical
choices, not tuned. Everything is a pure function of the arguments: the same call gives the
same gains, bit for bit (a test checks it). bench/tune_pid.py runs it and prints the figures.
"""

from __future__ import annotations

import math

import numpy as np

from autopilot.laws.gains import GainsError
from helisitl.analysis import metrics

from . import inprocess
from .compare import score

TUNED = ("pid_kp_pos", "pid_kp_vel", "pid_ki_vel", "pid_kd_vel", "pid_kp_posz", "pid_kp_velz", "pid_ki_velz",
         "pid_kp_att", "pid_kp_rate", "pid_ki_rate", "pid_kd_rate")  # fmt: skip
START = {"pid_kp_pos": 1.0, "pid_kp_vel": 2.0, "pid_ki_vel": 0.5, "pid_kd_vel": 0.05, "pid_kp_posz": 1.0,
         "pid_kp_velz": 3.0, "pid_ki_velz": 0.75, "pid_kp_att": 6.0, "pid_kp_rate": 20.0, "pid_ki_rate": 80.0,
         "pid_kd_rate": 0.05}  # fmt: skip


def objective(sc, gains: dict, duration: float, seeds) -> float:
    """Worst score over the seeds; inf for gains the validation rejects."""
    try:
        variant = sc.with_controller("pid").with_gains(**gains)
    except (GainsError, ValueError):
        return math.inf
    worst = 0.0
    for seed in seeds:
        m = metrics.compute(inprocess.series_from_runlog(inprocess.run(variant, duration=duration, seed=seed)))
        worst = max(worst, score(m))
    return worst


def tune(sc, *, duration=60.0, seeds=(1, 2, 3), n_random=80, spread=4.0, rounds=8, step=1.5, rng_seed=2024,
         start=START, report=None) -> tuple[dict, float, list]:  # fmt: skip
    """Run the procedure; returns (gains, objective, history of (stage, gains, objective))."""
    history = []

    def evaluate(stage, g):
        j = objective(sc, g, duration, seeds)
        history.append((stage, dict(g), j))
        if report is not None:
            report(stage, g, j)
        return j

    best = dict(start)
    best_j = evaluate("start", best)
    rng = np.random.default_rng(rng_seed)
    for _ in range(n_random):
        factors = np.exp(rng.uniform(-math.log(spread), math.log(spread), len(TUNED)))
        cand = {k: float(start[k] * f) for k, f in zip(TUNED, factors, strict=True)}
        j = evaluate("random", cand)
        if j < best_j:
            best, best_j = cand, j
    for _ in range(rounds):
        round_start = best_j
        for key in TUNED:
            for factor in (step, 1.0 / step):
                cand = dict(best, **{key: best[key] * factor})
                j = evaluate(f"coordinate {key}", cand)
                if j < best_j:
                    best, best_j = cand, j
                    break
        if best_j >= round_start:  # a full round without improvement: a local minimum at this step
            break
    return best, best_j, history
