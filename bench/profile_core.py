"""Where a step of the compiled closed loop spends its time (profile before optimising).

    .venv/bin/python bench/profile_core.py [--steps 200000]

numba code has no line profiler, so each stage of ``helisitl.run.inprocess.closed_loop`` is timed on
its own in a compiled loop over the states of a real paper run (ns of CPU time per step, median of 5), and
the whole loop with and without its per-step log writes.
"""

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from autopilot.laws.controller import REF_SIZE, new_buffers, run_step  # noqa: E402
from helisitl.core.jit import njit  # noqa: E402
from helisitl.core.wire_state import ODOMETRY_FIELDS, measure  # noqa: E402
from helisitl.run import inprocess, scenario  # noqa: E402
from simulator.dynamics import STATE_SIZE, step_into, truth_into  # noqa: E402


@njit
def t_measure(xs, reps):
    fields = np.empty(ODOMETRY_FIELDS)
    meas = np.empty(STATE_SIZE)
    acc = 0.0
    for _ in range(reps):
        for k in range(xs.shape[0]):
            measure(xs[k], fields, meas)
            acc += meas[0]
    return acc


@njit
def t_refs(n, table, dt):
    refs = np.empty(REF_SIZE)
    acc = 0.0
    for k in range(n):
        inprocess.evaluate_references(table, k * dt, refs)
        acc += refs[3]
    return acc


@njit
def t_controller(ms, refs, gains, dt, reps):
    state, cmd, out, work = new_buffers()
    acc = 0.0
    for _ in range(reps):
        for k in range(ms.shape[0]):
            run_step(ms[k], refs[k], gains, state, dt, k == 0, cmd, out, work)
            acc += cmd[0]
    return acc


@njit
def t_truth(xs, cmds, plant, dt, reps):
    truth = np.empty(12)
    acc = 0.0
    for _ in range(reps):
        for k in range(xs.shape[0]):
            truth_into(xs[k], cmds[k], k * dt, plant, truth)
            acc += truth[0]
    return acc


@njit
def t_plant(xs, cmds, plant, dt, draws, reps):
    out = np.empty(STATE_SIZE)
    acc = 0.0
    for _ in range(reps):
        for k in range(xs.shape[0]):
            step_into(xs[k], cmds[k], k * dt, dt, draws[k], plant, out)
            acc += out[0]
    return acc


def timed(fn, *args, n):
    fn(*args)  # compile
    times = []
    for _ in range(5):
        t0 = time.process_time()
        fn(*args)
        times.append(time.process_time() - t0)
    return float(np.median(times)) / n * 1e9


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=200_000)
    a = ap.parse_args()
    sc = scenario.load("paper")
    n = a.steps
    log = inprocess.run(sc, duration=n * sc.dt)
    xs_meas = log.meas.astype(np.float64)
    cmds = log.cmd.astype(np.float64)
    table = sc.reference_table()
    refs = np.empty((n, REF_SIZE))
    r = np.empty(REF_SIZE)
    for k in range(n):
        inprocess.evaluate_references(table, k * sc.dt, r)
        refs[k] = r
    draws = inprocess.noise(1, n)
    rows = {
        "measure (state -> ODOMETRY -> float32 -> state)": timed(t_measure, xs_meas, 1, n=n),
        "references (16 signals)": timed(t_refs, n, table, sc.dt, n=n),
        "controller run_step": timed(t_controller, xs_meas, refs, sc.gains, sc.dt, 1, n=n),
        "truth_into": timed(t_truth, xs_meas, cmds, sc.plant, sc.dt, 1, n=n),
        "plant step_into": timed(t_plant, xs_meas, cmds, sc.plant, sc.dt, draws, 1, n=n),
    }
    t0 = time.process_time()
    inprocess.run(sc, duration=n * sc.dt)
    rows["whole closed loop (inprocess.run, with logs)"] = (time.process_time() - t0) / n * 1e9
    for name, ns in rows.items():
        print(f"{name:<50}{ns:>9.0f} ns/step")
    parts = sum(v for k, v in rows.items() if not k.startswith("whole"))
    print(f"{'sum of the stages':<50}{parts:>9.0f} ns/step")


if __name__ == "__main__":
    main()
