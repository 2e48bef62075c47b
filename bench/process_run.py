"""The paper scenario as separate processes against the in-process run, and the lockstep rate.

    .venv/bin/python bench/process_run.py [--duration 180] [--seed 1]

Prints: wall time and steps/s of the multi-process lockstep run (recorder on), whether its
metrics equal the in-process run's, the largest position difference between the two runs,
and the lockstep rate with the recorder off (simulator + autopilot only).
"""

import argparse
import os
import subprocess
import sys
import time
import uuid

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from gcs import Vehicle  # noqa: E402
from gcs.transport import BusTransport  # noqa: E402
from helisitl.analysis import metrics  # noqa: E402
from helisitl.logs.logseries import series_from_log  # noqa: E402
from helisitl.run import inprocess, launcher, scenario  # noqa: E402
from helisitl.transport import bus as busmod  # noqa: E402


def rate_without_recorder(duration: float, seed: int) -> float:
    run_id, port = f"bench-{uuid.uuid4().hex[:6]}", busmod.free_tcp_port()
    member = ["--run-id", run_id, *busmod.BusConfig.member(port).to_args()]
    with busmod.Bus(run_id, 250, 190, "bench", busmod.BusConfig.hub(port)) as bus:
        ap = subprocess.Popen([sys.executable, "-m", "autopilot.process", "--scenario", "paper",
                               "--scenario-trajectory", *member])  # fmt: skip
        try:
            with Vehicle(BusTransport(bus)) as vehicle:
                vehicle.wait_heartbeat(60)
                vehicle.action.arm()
                vehicle.action.set_mode("trajectory")
            out = subprocess.run([sys.executable, "-m", "simulator.process", "--scenario", "paper", "--duration",
                                  str(duration), "--seed", str(seed), *member], capture_output=True, text=True,
                                 check=True).stdout  # fmt: skip
        finally:
            ap.terminate()
            ap.wait()
    counters = {k: float(v) for v, k in (item.split() for item in out.split(":", 1)[1].split(","))}
    return counters["steps"] / counters["wall_s"]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=180.0)
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()
    sc = scenario.load("paper")
    print(f"lockstep rate, recorder off, 20 s: {rate_without_recorder(20.0, a.seed):.0f} steps/s", flush=True)
    t0 = time.monotonic()
    m, log, _ = launcher.run(sc, "paper", duration=a.duration, seed=a.seed, speed=None, log_path=None, udp=None,
                             quiet=True)  # fmt: skip
    wall = time.monotonic() - t0
    ref = inprocess.run(sc, duration=a.duration, seed=a.seed)
    s = series_from_log(log, sc.gains.thrust_fullscale, sc.gains.torque_fullscale, sc.control_dt_us * 1e-6)
    n = len(ref.t)
    print(
        f"multi-process lockstep, recorder on: {a.duration:g} s simulated in {wall:.1f} s wall "
        f"(launcher total, start-up included): {n / wall:.0f} control frames/s"
    )
    print(f"log {log}: {os.path.getsize(log) / 1e6:.1f} MB")
    print(f"frames in log {len(s['t'])} of {n}")
    print("metrics identical to in-process:", m == metrics.compute(inprocess.series_from_runlog(ref)))
    if len(s["t"]) == n:
        diff = np.max(np.abs(s["positions"] - ref.meas[:, 0:3].astype(np.float64)))
        print(f"largest |position difference| between the two runs: {diff:.3g} m")


if __name__ == "__main__":
    main()
