"""A user's controller against the shipped ``pid``: plant steps per wall second in process, and the
separate processes' real-time factor (issue 22; figures for the note, not a timed test).

    PYTHONPATH=.:<dir where heli-lqr is installed> .venv/bin/python bench/controllers.py [--duration 30]

In process: each controller flies the paper scenario once to warm up (compile or load the caches), then
``--repeat`` times; the best wall time counts (the machine is shared). The example runs in both its forms
(``lqr``: plain Python, called per frame; ``lqr_compiled``: numba, inside the compiled loop). Separate
processes: ``heli-sitl run`` in lockstep (no speed cap, recorder on), the simulator's achieved real-time factor,
``--process-repeat`` runs of each controller taken in turn (pid, the example, pid, ...) so that a change in the
shared machine's load falls on both; the median of each and the load average are printed.
"""

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from helisitl.run import inprocess, scenario  # noqa: E402


def steps_per_s(name: str, duration: float, repeat: int) -> float:
    sc = scenario.load("paper").with_controller(name)
    inprocess.run(sc, duration=min(duration, 1.0))  # warm: compiled or loaded from the cache
    best = float("inf")
    for _ in range(repeat):
        began = time.perf_counter()
        inprocess.run(sc, duration=duration)
        best = min(best, time.perf_counter() - began)
    return duration / sc.dt / best


def process_rtf(name: str, duration: float) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        out = subprocess.run([sys.executable, "-m", "helisitl.run.cli", "run", "--scenario", "paper", "--duration",
                              str(duration), "--controller", name, "--log", os.path.join(tmp, "run.mcap")],
                             capture_output=True, text=True)  # fmt: skip
    found = re.search(r"achieved x([0-9.]+) real time", out.stdout) or re.search(r"([0-9.]+) rtf", out.stderr)
    if found is None:
        raise RuntimeError(f"{name}: no real-time factor in the output:\n{out.stdout[-800:]}{out.stderr[-800:]}")
    return float(found.group(1))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=30.0, help="simulated s per run (default 30)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--no-processes", action="store_true", help="skip the separate-process runs")
    ap.add_argument("--no-in-process", action="store_true", help="skip the in-process runs")
    ap.add_argument("--process-repeat", type=int, default=3, help="separate-process runs of each (default 3)")
    ap.add_argument("--against", default="lqr_compiled", help="the controller flown against pid as processes")
    a = ap.parse_args()
    if not a.no_in_process:
        rates = {name: steps_per_s(name, a.duration if name != "lqr" else min(a.duration, 10.0), a.repeat)
                 for name in ("pid", "lqr_compiled", "lqr")}  # fmt: skip
        for name, rate in rates.items():
            print(f"in process  {name:13s} {rate:12,.0f} plant steps/s  ({rates['pid'] / rate:5.2f}x pid's time)")
    if not a.no_processes:
        names = ("pid", a.against)
        rtf = {name: [] for name in names}
        for _ in range(a.process_repeat):
            for name in names:
                rtf[name].append(process_rtf(name, a.duration))
                print(f"processes   {name:13s} x{rtf[name][-1]:.2f} real time  (load {os.getloadavg()[0]:.1f})",
                      flush=True)  # fmt: skip
        median = {name: statistics.median(values) for name, values in rtf.items()}
        print(
            f"rtf ratio {a.against} / pid (medians x{median[a.against]:.2f} / x{median['pid']:.2f}): "
            f"{median[a.against] / median['pid']:.2f}; per pair "
            + ", ".join(f"{b / p:.2f}" for p, b in zip(rtf["pid"], rtf[a.against], strict=True))
        )


if __name__ == "__main__":
    main()
