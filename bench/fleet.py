"""A fleet in one world: its throughput and real-time factor as the number of vehicles grows, and where the time goes.

    .venv/bin/python bench/fleet.py [--vehicles 1,2,4,8] [--duration 30] [--json PATH] [--no-pin]

For each N, ``heli-sitl run --scenario paper --vehicles N`` (one simulator stepping N plants, N autopilots, the
recorder on, as a user types it) for ``--duration`` simulated seconds: the world's real-time factor (simulated
seconds per wall second, from heli-sim's summary), the fleet's throughput (vehicle-seconds per wall second: N
times it), the command-to-summary wall time, and the CPU each process spent per control frame of the world over
the flight (utime + stime from /proc, sampled while the run goes, start-up left out: bench/lockstep_line.py's
sampler), the simulator's main thread apart from its zenoh threads, the autopilots summed and per vehicle, the
recorder and the launcher; with the load average beside them. A table on stdout, everything in ``--json``.

Run it on a quiet machine (the figures are the machine's, not the code's alone): each N starts N + 3
processes, and the first run after a change compiles the hot path (~70 s; the others load numba's cache).
"""

import argparse
import json
import os
import re
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "bench"))

from lockstep_line import HELI_SITL, load, sampled_run  # noqa: E402 - the same sampled run and load figure

COUNTER = re.compile(r"([\d.]+) (\w+)")


def world_counters(stdout: str) -> dict:
    """The world's figures from heli-sim's summary line (one vehicle: its counters, N the world's part)."""
    line = re.search(r"heli-sim: (.*)", stdout)
    if line is None:
        return {}
    text = line.group(1)
    if "world: " in text:
        return {k: float(v) for v, k in COUNTER.findall(text.rpartition("world: ")[2])}
    counters = {k: float(v) for v, k in COUNTER.findall(text)}
    return {"vehicles": 1.0, **counters, "vehicle_s_per_wall_s": counters.get("rtf")}


def run_fleet(n: int, duration: float, tmp: Path, pin: bool = True) -> dict:
    log, mjson = tmp / f"fleet-{n}.mcap", tmp / f"fleet-{n}.json"
    cmd = [*HELI_SITL, "run", "--scenario", "paper", "--vehicles", str(n), "--duration", repr(duration),
           "--log", str(log), "--metrics-json", str(mjson), *([] if pin else ["--no-pin"])]  # fmt: skip
    done, sampler, wall = sampled_run(cmd)
    world = world_counters(done.stdout)
    out = {"vehicles": n, "exit": done.returncode, "command_to_summary_s": round(wall, 1),
           "rtf": world.get("rtf"), "vehicle_s_per_wall_s": world.get("vehicle_s_per_wall_s"),
           "frames": world.get("frames"), "wall_s": world.get("wall_s"),
           "sim_main_thread_us_per_frame": world.get("cpu_us_per_frame"), "load": load()}  # fmt: skip
    if world.get("frames"):
        cpu = sampler.per_frame(world["frames"], world.get("wall_s", 0.0))
        out["cpu_us_per_frame"] = cpu
        pilots = cpu.get("autopilot", {})
        out["autopilot_us_per_vehicle_frame"] = round((pilots.get("main_us", 0.0) + pilots.get("threads_us", 0.0))
                                                      / n, 1)  # fmt: skip
    if done.returncode != 0:
        out["stderr"] = done.stderr[-2000:]
    return out


def _us(cpu: dict, role: str, part: str | None = None) -> str:
    """A role's CPU per frame (main thread, other threads, or both) for the table."""
    c = cpu.get(role)
    if not c:
        return f"{'-':>9}"
    return f"{c.get('main_us', 0.0) + c.get('threads_us', 0.0) if part is None else c.get(part, 0.0):9.1f}"


def _num(v, width: int) -> str:
    return f"{v:{width}.2f}" if isinstance(v, float) else f"{'-':>{width}}"


def table(rows: list[dict]) -> str:
    head = (f"{'N':>3} {'rtf':>7} {'veh-s/s':>8} {'wall s':>7} {'sim main':>9} {'sim zenoh':>9} {'autopilots':>10} "
            f"{'per veh':>8} {'recorder':>9} {'launcher':>9}  load  (CPU: us per world frame)")  # fmt: skip
    lines = [head]
    for r in rows:
        cpu = r.get("cpu_us_per_frame", {})
        status = "" if r["exit"] == 0 else f"  EXIT {r['exit']}"
        lines.append(f"{r['vehicles']:>3} {_num(r['rtf'], 7)} {_num(r['vehicle_s_per_wall_s'], 8)} "
                     f"{_num(r['wall_s'], 7)} {_us(cpu, 'simulator', 'main_us')} {_us(cpu, 'simulator', 'threads_us')} "
                     f"{_us(cpu, 'autopilot'):>10} {r.get('autopilot_us_per_vehicle_frame', '-'):>8} "
                     f"{_us(cpu, 'recorder')} {_us(cpu, 'launcher')}  {r['load'][0]}{status}")  # fmt: skip
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", default="1,2,4,8", help="the fleet sizes, comma-separated")
    ap.add_argument("--duration", type=float, default=30.0, help="simulated seconds of each run")
    ap.add_argument("--json", metavar="PATH", help="write the figures here")
    ap.add_argument("--no-pin", dest="pin", action="store_false", help="heli-sitl run --no-pin")
    a = ap.parse_args(argv)
    sizes = [int(v) for v in a.vehicles.split(",")]
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-fleet-") as tmp:
        for n in sizes:
            rows.append(run_fleet(n, a.duration, Path(tmp), a.pin))
            print(f"N = {n}: exit {rows[-1]['exit']}, x{rows[-1]['rtf']} real time", file=sys.stderr, flush=True)
    print(f"Fleet in one world, scenario paper, {a.duration:g} s simulated, recorder on"
          f"{'' if a.pin else ', unpinned'} ({os.cpu_count()} CPUs):")  # fmt: skip
    print(table(rows))
    figures = {"duration_s": a.duration, "pin": a.pin, "cpus": os.cpu_count(), "runs": rows}
    if a.json:
        Path(a.json).write_text(json.dumps(figures, indent=2))
    return 0 if all(r["exit"] == 0 for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
