"""The autopilot's and the simulator's per-frame CPU without a bus: the work each process does per control
frame in Python, apart from the line and zenoh (the paper scenario, flying, the autopilot in mode trajectory).

    .venv/bin/python bench/state_cpu.py [--frames 5000] [--repeat 5] [--profile]

The autopilot (:class:`autopilot.process.Autopilot`) runs on a bus that keeps nothing (its puts and batches
are no-ops): ``on_state_values`` for ``--frames`` states of the initial state, stamps 4 ms apart. Thread CPU
(``time.thread_time``) per state, the best of ``--repeat``: load disturbs the best little. ``--profile``
prints a cProfile ranking of one repeat instead.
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

from fakes import FakeBus, hover_fields  # noqa: E402

from autopilot import process as ap_mod  # noqa: E402
from helisitl.core import scenario as scenario_mod  # noqa: E402
from helisitl.protocol.constants import TRAJECTORY  # noqa: E402


class _Keep:
    def add(self, frame, t_us):
        pass

    def flush(self):
        pass

    def bound(self, seq):
        pass


class LeanBus(FakeBus):
    """A bus whose per-frame outputs cost nothing: what is measured is the process's own work."""

    def frame_publisher(self, name):
        return lambda frame: None

    def batcher(self, name, span_us=0):
        return _Keep()

    def publish(self, msg):
        return self._encoder.pack(msg)


def autopilot_frames(frames: int):
    sc = scenario_mod.parse_file("paper")
    pilot = ap_mod.Autopilot(sc, LeanBus())
    pilot.armed, pilot.mode = True, TRAJECTORY
    fields = hover_fields(sc)
    period = pilot.ctrl_period_us
    state = [0]

    def run():
        t = state[0]
        for k in range(frames):
            pilot.on_state_values((t + k) * period, fields)
        state[0] = t + frames

    return run


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=5000)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--profile", action="store_true")
    a = ap.parse_args()
    run = autopilot_frames(a.frames)
    run()  # warm
    if a.profile:
        prof = cProfile.Profile()
        prof.runcall(run)
        pstats.Stats(prof).sort_stats("tottime").print_stats(30)
        return 0
    best = float("inf")
    for _ in range(a.repeat):
        t0 = time.thread_time()
        run()
        best = min(best, time.thread_time() - t0)
    print(f"autopilot on_state_values: {1e6 * best / a.frames:.1f} us CPU per state (best of {a.repeat})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
