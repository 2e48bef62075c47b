"""Profile both loops of the lockstep pair as separate processes: heli-autopilot and heli-sim under cProfile
on one run's hub (the autopilot armed in mode trajectory, as ``heli-sitl run`` flies it), the paper scenario.

    .venv/bin/python bench/profile_pair.py [--duration 20] [--line auto] [--top 25] [--out DIR]

Prints each process's ``--top`` functions by their own time (tottime) and by cumulative time; the .prof files
stay in ``--out``. cProfile's cost per call inflates small functions: read the ranking, not the figures.
"""

import argparse
import os
import pstats
import signal
import subprocess
import sys
import tempfile
import uuid
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from gcs import Vehicle  # noqa: E402
from gcs.transport import BusTransport  # noqa: E402
from helisitl.transport import bus as busmod  # noqa: E402


def _start(module: str, prof: Path, member: list[str], *args: str) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    argv = [sys.executable, "-m", "cProfile", "-o", str(prof), "-m", module, *member, *args]
    return subprocess.Popen(argv, cwd=REPO, env=env, stdout=subprocess.PIPE, text=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--line", choices=("auto", "local", "zenoh"), default="auto")
    ap.add_argument("--top", type=int, default=25)
    ap.add_argument("--out", metavar="DIR")
    a = ap.parse_args()
    out = Path(a.out or tempfile.mkdtemp(prefix="heli-prof-"))
    out.mkdir(parents=True, exist_ok=True)
    run_id, port = f"prof-{uuid.uuid4().hex[:8]}", busmod.free_tcp_port()
    member = ["--run-id", run_id, *busmod.BusConfig.member(port).to_args(), "--line", a.line]
    with busmod.Bus(run_id, 255, 190, "hub", busmod.BusConfig.hub(port)) as bus:
        pilot = _start("autopilot.process", out / "autopilot.prof", member, "--scenario", "paper",
                       "--scenario-trajectory")  # fmt: skip
        try:
            with Vehicle(BusTransport(bus)) as vehicle:
                vehicle.wait_heartbeat(120)
                vehicle.action.arm()
                vehicle.action.set_mode("trajectory")
            sim = _start("simulator.process", out / "simulator.prof", member, "--scenario", "paper", "--duration",
                         repr(a.duration))  # fmt: skip
            sim_out, _ = sim.communicate(timeout=600)
            print(sim_out.strip())
        finally:
            pilot.send_signal(signal.SIGINT)  # a clean exit: cProfile writes its file
            pilot.wait(60)
    for name in ("simulator", "autopilot"):
        stats = pstats.Stats(str(out / f"{name}.prof"))
        print(f"\n== {name}: by own time")
        stats.sort_stats("tottime").print_stats(a.top)
        print(f"== {name}: by cumulative time")
        stats.sort_stats("cumulative").print_stats(a.top)
    print(f"profiles in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
