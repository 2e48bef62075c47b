"""Speed of the compiled core (what a Monte Carlo of many seeds costs): cold and warm start, one run, a batch.

    .venv/bin/python bench/bench_core.py [--duration 30] [--seeds 8] [--rates 1000,500,250]

Prints (wall and CPU time; on a shared machine CPU time is the steadier figure):
- cold start: a fresh process with an empty numba cache, import + first compile + a 10 ms run;
  warm start: the same with the cache filled (what every later process pays);
- plant steps/s of one run at the scenario's control rate: ``inprocess.run`` (with its per-frame
  log) and the Monte Carlo runner (metrics gathered in the loop, no log), steady state (a long
  run minus a short one);
- the plain NumPy rendering (bench/numpy_loop.py, same control frames) and the ratio;
- the Monte Carlo runner at other ``[run] control_rate_hz`` values (the 1 kHz plant every step,
  the controller every 1000/rate steps);
- seed-steps/s of a batch on all cores (heli-sitl montecarlo's local pool).
"""

import argparse
import os
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
sys.path.insert(0, os.path.dirname(__file__))

import numpy_loop  # noqa: E402

from helisitl.run import executors, inprocess, montecarlo, scenario  # noqa: E402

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


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=30.0, help="simulated seconds of the long run")
    ap.add_argument("--seeds", type=int, default=8, help="batch size for the all-cores figure")
    ap.add_argument("--rates", default="1000,500,250", help="control rates (Hz) for the runner figure")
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
        f"inprocess.run (per-frame log):          {steps / (wl - ws):>10,.0f} steps/s wall "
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
    print(f"(scenario paper: plant {1 / sc.dt:g} Hz, controller {sc.control_rate_hz:g} Hz)")
    for rate in (float(r) for r in a.rates.split(",")):
        raw = {**sc.raw, "run": {**sc.raw["run"], "control_rate_hz": rate}}
        rated = montecarlo.Runner(montecarlo.Spec(raw, sc.source, long_))
        rated.run(1)
        one = []
        w, c = clocked(lambda rated=rated, one=one: one.append(rated.run(2)))
        n, lost = one[0]["steps"], one[0]["metrics"]["lost"]
        print(f"Monte Carlo run, controller {rate:>5g} Hz: {n / w:>10,.0f} steps/s wall {n / c:>10,.0f} CPU"
              f"{f'  (lost after {n * sc.dt:g} s)' if lost else ''}")  # fmt: skip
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
