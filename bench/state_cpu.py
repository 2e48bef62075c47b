"""The autopilot's and the simulator's per-frame CPU without a bus: the work each process does per control
frame in Python, apart from the line and zenoh (the paper scenario, flying, the autopilot in mode trajectory).

    .venv/bin/python bench/state_cpu.py [--frames 5000] [--repeat 5] [--profile]

The autopilot (:class:`autopilot.process.Autopilot`) runs on a bus that keeps nothing (its puts and batches
are no-ops): ``on_state_values`` for ``--frames`` states of the initial state, stamps 4 ms apart. The
simulator (:class:`simulator.vehicle.Simulator`) flies ``--frames`` frames (at most 1500) on a bus whose line
answers each state at once with a hovering command (the packing, the batches' packing and the plant's steps counted, the
puts not). Thread CPU (``time.thread_time``) per frame, the best of ``--repeat``: load disturbs the best
little. ``--profile`` prints a cProfile ranking of one repeat of each instead.
"""

import argparse
import cProfile
import pstats
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests"))

from fakes import AnsweringSimBus, DroppingBus, hover_controls, hover_fields  # noqa: E402

from autopilot import process as ap_mod  # noqa: E402
from helisitl.core import scenario as scenario_mod  # noqa: E402
from helisitl.protocol import codec  # noqa: E402
from helisitl.protocol.constants import TRAJECTORY  # noqa: E402
from simulator import process as sim_mod  # noqa: E402

SIM_FRAMES_MAX = 1500  # 6 s: the open-loop hover of the simulator's bench drifts away after ~10 s


LeanBus = DroppingBus  # a bus whose per-frame outputs cost nothing: the process's own work is measured


def autopilot_frames(frames: int):
    sc = scenario_mod.parse_file("paper")
    pilot = ap_mod.Autopilot(sc, LeanBus())
    pilot.armed, pilot.mode = True, TRAJECTORY
    fields = hover_fields(sc)
    period = pilot.ctrl_period_us
    state = [0]

    def run() -> float:
        t = state[0]
        t0 = time.thread_time()
        for k in range(frames):
            pilot.on_state_values((t + k) * period, fields)
        state[0] = t + frames
        return time.thread_time() - t0

    return run, frames


def simulator_frames(frames: int):
    sc = scenario_mod.parse_file("paper")
    controls = hover_controls(sc)
    frames = min(frames, SIM_FRAMES_MAX)
    duration = frames * sc.control_every * sc.dt

    def run() -> float:
        sim = sim_mod.Simulator(sc, 1, AnsweringSimBus(controls))
        t0 = time.thread_time()
        sim.run(duration)
        spent = time.thread_time() - t0
        assert sim.counters["frames"] == frames and codec.COMMAND_STAMP == 0
        return spent

    return run, frames


def best_per_frame(run, frames: int, repeat: int) -> float:
    return 1e6 * min(run() for _ in range(repeat)) / frames


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=5000)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--profile", action="store_true")
    a = ap.parse_args()
    runs = {"autopilot on_state_values": autopilot_frames(a.frames), "simulator frame": simulator_frames(a.frames)}
    for name, (run, frames) in runs.items():
        run()  # warm
        if a.profile:
            prof = cProfile.Profile()
            prof.runcall(run)
            print(f"== {name}")
            pstats.Stats(prof).sort_stats("tottime").print_stats(25)
        else:
            us = best_per_frame(run, frames, a.repeat)
            print(f"{name}: {us:.1f} us CPU per frame (best of {a.repeat})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
