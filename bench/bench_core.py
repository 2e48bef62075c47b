"""Speed of the compiled core (issue 15): cold and warm start, one run, a batch over seeds.

    .venv/bin/python bench/bench_core.py [--duration 30] [--seeds 8] [--hold 4]

Prints (wall and CPU time; on a shared machine CPU time is the steadier figure):
- cold start: a fresh process with an empty numba cache, import + first compile + a 10 ms run;
  warm start: the same with the cache filled (what every later process pays);
- steps/s of one run: ``inprocess.run`` (with its per-step log) and the Monte Carlo runner
  (metrics gathered in the loop, no log), steady state (a long run minus a short one);
- the plain NumPy rendering (bench/numpy_loop.py) and the ratio;
- seed-steps/s of a batch on all cores (heli-sitl montecarlo's local pool);
- the same loop with the controller held for --hold plant steps (a 1 kHz plant with a
  1000/hold Hz controller), the controller-rate option another branch adds: per-core rate.
"""

import argparse
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
sys.path.insert(0, os.path.dirname(__file__))

import numpy_loop  # noqa: E402

from autopilot.controller import REF_SIZE, new_buffers, run_step  # noqa: E402
from helisitl.core.jit import njit  # noqa: E402
from helisitl.core.wire_state import ODOMETRY_FIELDS, measure  # noqa: E402
from helisitl.run import executors, inprocess, montecarlo, online_metrics, scenario  # noqa: E402  # noqa: E402
from simulator.dynamics import STATE_SIZE, step_and_truth_into  # noqa: E402

START = ("import time; t = time.perf_counter(); from helisitl.run import inprocess, scenario; "
         "inprocess.run(scenario.load('paper'), duration=0.01); print(time.perf_counter() - t)")  # fmt: skip


def start_times() -> tuple[float, float]:
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        cold, warm = (float(subprocess.run([sys.executable, "-c", START], env=env, check=True, capture_output=True,
                                           text=True).stdout) for _ in range(2))  # fmt: skip
    return cold, warm


def clocked(fn):
    w, c = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - w, time.process_time() - c


@njit
def held_loop(n, hold, x, ctrl, dt_us, ref_table, gains, plant, draws, acc, err, hodo):
    """The scoring loop with the controller run every ``hold`` plant steps (its dt = hold dt) and its
    command held in between; state and bounds are still measured and scored every plant step."""
    state, cmd, out, work = ctrl
    x_next, meas, truth = np.empty(STATE_SIZE), np.empty(STATE_SIZE), np.empty(12)
    fields, refs = np.empty(ODOMETRY_FIELDS), np.empty(REF_SIZE)
    dt = dt_us * 1e-6
    for k in range(n):
        t = (k * dt_us) * 1e-6
        measure(x, fields, meas)
        inprocess.evaluate_references(ref_table, t, refs)
        if k % hold == 0:
            run_step(meas, refs, gains, state, dt * hold, k == 0, cmd, out, work)
        step_and_truth_into(x, cmd, t, dt, draws[k], plant, x_next, truth)
        online_metrics.record(k, meas, out, truth, cmd, acc, err, hodo)
        x[:] = x_next
        if inprocess.lost(x):
            return k + 1
    return n


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=30.0, help="simulated seconds of the long run")
    ap.add_argument("--seeds", type=int, default=8, help="batch size for the all-cores figure")
    ap.add_argument("--hold", type=int, default=4)
    a = ap.parse_args()
    sc = scenario.load("paper")
    print(f"load average before: {', '.join(f'{v:.2f}' for v in os.getloadavg())}, cores: {montecarlo.default_jobs()}")
    cold, warm = start_times()
    print(f"cold start (empty numba cache: import, compile, 10 ms run): {cold:6.1f} s wall")
    print(f"warm start (cache filled):                                  {warm:6.2f} s wall")
    short, long_ = 5.0, a.duration
    inprocess.run(sc, duration=0.01)
    ws, cs = clocked(lambda: inprocess.run(sc, duration=short))
    wl, cl = clocked(lambda: inprocess.run(sc, duration=long_))
    steps = (long_ - short) / sc.dt
    print(
        f"inprocess.run (per-step log):           {steps / (wl - ws):>10,.0f} steps/s wall "
        f"{steps / (cl - cs):>10,.0f} CPU"
    )
    spec = montecarlo.Spec(sc.raw, sc.source, long_)
    runner = montecarlo.Runner(spec)
    runner.run(1)
    w, c = clocked(lambda: runner.run(2))
    mc_cpu = long_ / sc.dt / c
    print(f"Monte Carlo run (metrics in the loop):  {long_ / sc.dt / w:>10,.0f} steps/s wall {mc_cpu:>10,.0f} CPU")
    w, c = clocked(lambda: numpy_loop.run(sc, 1.0))
    np_cpu = 1.0 / sc.dt / c
    print(f"plain NumPy rendering:                  {1.0 / sc.dt / w:>10,.0f} steps/s wall {np_cpu:>10,.0f} CPU")
    print(f"ratio Monte Carlo core / NumPy (CPU):   {mc_cpu / np_cpu:>10.0f} x")
    n = int(round(long_ / sc.dt))
    for hold in (1, a.hold):
        acc = online_metrics.new_accumulator()
        err, hodo = np.empty((n, 6)), np.empty((n, 6))
        args = (sc.x0.copy(), new_buffers(), sc.dt_us, sc.reference_table(), sc.gains, sc.plant,
                inprocess.noise(1, n), acc, err, hodo)  # fmt: skip
        held_loop(10, hold, *args)
        args = (sc.x0.copy(), new_buffers(), *args[2:])
        w, c = clocked(lambda hold=hold, args=args: held_loop(n, hold, *args))
        print(f"controller every {hold} plant step(s):        {n / w:>10,.0f} steps/s wall {n / c:>10,.0f} CPU")
    jobs = montecarlo.default_jobs()
    seeds = list(range(1, a.seeds + 1))
    got = []
    w = time.perf_counter()
    executors.run_local(spec, seeds, jobs, got.append)
    w = time.perf_counter() - w
    total = sum(r["steps"] for r in got)
    print(f"batch of {len(seeds)} x {long_:g} s on {jobs} processes:    {total / w:>10,.0f} seed-steps/s wall")
    print(f"load average after: {', '.join(f'{v:.2f}' for v in os.getloadavg())}")


if __name__ == "__main__":
    main()
