"""The lockstep pair's round trip with and without the recorder: what each awake process costs.

    .venv/bin/python bench/lockstep_alone.py [--duration 20] [--runs 2]

Starts heli-autopilot and heli-sim by hand on a hub held by this process (no launcher), arms and
flies the paper scenario, and prints the simulator's command-response round trip per control frame
(``wait_us_per_frame``) and real-time factor: the pair alone, then with ``heli-log record`` running.
``bench/realtime.py`` measures the whole main job (launcher and recorder) beside the raw zenoh floor.
"""

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

from gcs import Vehicle
from gcs.transport import BusTransport
from helisitl.transport import bus as busmod


def fly(duration: float, record: bool, tmp: Path) -> dict:
    port, run = busmod.free_tcp_port(), "alone-" + uuid.uuid4().hex[:8]
    member = busmod.BusConfig.member(port).to_args()
    procs = []
    with busmod.Bus(run, 255, 190, "bench", busmod.BusConfig.hub(port)) as bus:
        try:
            if record:
                procs.append(subprocess.Popen([sys.executable, "-m", "helisitl.logs.logcli", "record", "--run-id", run,
                                               *member, "--out", str(tmp / f"{run}.mcap")]))  # fmt: skip
                time.sleep(3.0)  # its subscription in place before the flight
            procs.append(subprocess.Popen([sys.executable, "-m", "autopilot.process", "--run-id", run, *member,
                                           "--scenario", "paper", "--scenario-trajectory"]))  # fmt: skip
            with Vehicle(BusTransport(bus)) as vehicle:
                vehicle.wait_heartbeat(60)
                vehicle.action.arm()
                vehicle.action.set_mode("trajectory")
            sim_cmd = [sys.executable, "-m", "simulator.process", "--run-id", run, *member, "--scenario", "paper",
                       "--duration", repr(duration)]  # fmt: skip
            sim = subprocess.run(sim_cmd, capture_output=True, text=True, timeout=600)
        finally:
            for proc in reversed(procs):
                proc.send_signal(2)
                proc.wait(timeout=30)
    counters = dict((k, float(v)) for v, k in re.findall(r"([\d.]+) (\w+)", sim.stdout))
    return {"wait_us_per_frame": counters.get("wait_us_per_frame"), "rtf": counters.get("rtf")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds per run")
    ap.add_argument("--runs", type=int, default=2)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(a.runs):
            for record in (False, True):
                r = fly(a.duration, record, Path(tmp))
                what = "pair + recorder" if record else "pair alone     "
                print(f"{what} round trip {r['wait_us_per_frame']} us/frame, x{r['rtf']} real time "
                      f"(load {os.getloadavg()[0]:.2f})", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
