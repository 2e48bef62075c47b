"""Acceptance figures of the lockstep loop: the README's main job, as a user types it.

    .venv/bin/python bench/realtime.py [--runs 3] [--duration 180] [--rates 1000,500,250] [--json PATH]

1. the raw zenoh ping-pong floor (two Python processes, 100-byte payload, blocking FIFO receive),
   measured now, on this machine;
2. ``heli-sitl run --scenario paper`` (lockstep, recorder on) ``--runs`` times: wall seconds from
   the command to its summary, the achieved real-time factor, the simulator's command-response
   round trip per control frame (its wall time waiting for each frame's command, mean) and the
   floor / round-trip ratio, the whole frame's wall time (state out to state out) and floor / frame,
   whether the metrics equal the in-process run's bit for bit;
   medians over the runs;
3. the same job with the controller at each of ``--rates`` (a copy of the paper scenario with
   ``[run] control_rate_hz`` changed): real-time factor, and whether the vehicle was kept.

The machine's load average is printed with every figure: on a shared machine they are noisy.
"""

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from bench_bus import bench_latency_line, bench_latency_raw  # noqa: E402

from helisitl.analysis import metrics  # noqa: E402
from helisitl.run import inprocess, placement, scenario  # noqa: E402

HELI_SITL = [sys.executable, "-m", "helisitl.run.cli"]


def load() -> list[float]:
    return [round(v, 2) for v in os.getloadavg()]


def run_job(scenario_arg: str, duration: float | None, tmp: Path, tag: str) -> dict:
    log, mjson = tmp / f"{tag}.mcap", tmp / f"{tag}.json"
    cmd = [*HELI_SITL, "run", "--scenario", scenario_arg, "--log", str(log), "--metrics-json", str(mjson)]
    if duration is not None:
        cmd += ["--duration", repr(duration)]
    t0 = time.monotonic()
    done = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, env=dict(os.environ, PYTHONPATH=str(REPO)))
    wall = time.monotonic() - t0
    out = done.stdout
    rtf = re.search(r"achieved x([\d.]+) real time", out)
    sim = re.search(r"heli-sim: (.*)", out)
    counters = {k: float(v) for v, k in re.findall(r"([\d.]+) (\w+)", sim.group(1))} if sim else {}
    result = {"command_to_summary_s": round(wall, 1), "exit": done.returncode,
              "rtf": float(rtf.group(1)) if rtf else None, "sim": counters, "load": load(),
              "log_MB": round(log.stat().st_size / 1e6, 1) if log.exists() else None}  # fmt: skip
    if mjson.exists():
        result["metrics"] = json.loads(mjson.read_text())
    if done.returncode not in (0, 1):
        result["stderr"] = done.stderr[-2000:]
    return result


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--duration", type=float, default=None, help="simulated s (default: the scenario's, 180)")
    ap.add_argument("--rates", default="1000,500,250", help="controller rates in Hz to fly the job at")
    ap.add_argument("--pings", type=int, default=5000)
    ap.add_argument("--json", metavar="PATH")
    a = ap.parse_args()
    report = {"cpus": os.cpu_count()}

    p50, p99 = bench_latency_raw(a.pings, 100)
    report["zenoh_floor"] = {"p50_us": round(p50, 1), "p99_us": round(p99, 1), "n": a.pings, "load": load()}
    print(
        f"1. raw zenoh ping-pong, 100 B, blocking FIFO receive: p50 {p50:.0f} us, p99 {p99:.0f} us "
        f"(n={a.pings}; load {load()})",
        flush=True,
    )
    # the same on the lockstep line's terms (low-latency transport, both ends on one CPU as the launcher
    # places the pair): the stricter floor, the transport's own cost as the pair uses it
    placed = placement.reserve()
    cpu = placed.pair if placed is not None else None
    if placed is not None:
        placed.release()  # measured before the runs: they take it again
    line50, line99 = bench_latency_line(a.pings, 100, cpu)
    report["zenoh_floor_as_the_line"] = {"p50_us": round(line50, 1), "p99_us": round(line99, 1), "cpu": cpu,
                                         "load": load()}  # fmt: skip
    print(
        f"   ... low-latency transport, both ends on CPU {cpu} (as the lockstep line): p50 {line50:.0f} us, "
        f"p99 {line99:.0f} us",
        flush=True,
    )

    sc = scenario.load("paper")
    ref = metrics.compute(inprocess.series_from_runlog(inprocess.run(sc, duration=a.duration)))
    runs = []
    with tempfile.TemporaryDirectory(prefix="heli-rt-") as tmp:
        tmp = Path(tmp)
        print(
            f"2. heli-sitl run --scenario paper (lockstep, recorder on, controller {sc.control_rate_hz:g} Hz, "
            f"plant {1 / sc.dt:g} Hz), {a.runs} runs",
            flush=True,
        )
        for i in range(a.runs):
            r = run_job("paper", a.duration, tmp, f"paper-{i}")
            wait = r["sim"].get("wait_us_per_frame")
            r["round_trip_us_per_frame"] = wait
            r["floor_over_round_trip"] = round(p50 / wait, 3) if wait else None
            r["line_floor_over_round_trip"] = round(line50 / wait, 3) if wait else None
            frames, wall = r["sim"].get("frames"), r["sim"].get("wall_s")
            r["frame_us"] = round(1e6 * wall / frames, 1) if frames and wall else None  # the whole frame
            r["floor_over_frame"] = round(p50 / r["frame_us"], 3) if r["frame_us"] else None
            r["metrics_equal_in_process"] = r.get("metrics") == ref
            r.pop("metrics", None)
            runs.append(r)
            print(
                f"   run {i + 1}: {r['command_to_summary_s']:.1f} s command to summary, x{r['rtf']} real time, "
                f"round trip {wait} us/frame (floor/round trip {r['floor_over_round_trip']}, line floor/round trip "
                f"{r['line_floor_over_round_trip']}), whole frame "
                f"{r['frame_us']} us (floor/frame {r['floor_over_frame']}), metrics = "
                f"in-process: {r['metrics_equal_in_process']}, log {r['log_MB']} MB, exit {r['exit']} "
                f"(load {r['load']})",
                flush=True,
            )
        ok = [r for r in runs if r["rtf"] is not None]
        report["paper"] = {
            "runs": runs,
            "median_rtf": statistics.median(r["rtf"] for r in ok) if ok else None,
            "median_command_to_summary_s": statistics.median(r["command_to_summary_s"] for r in runs),
            "median_floor_over_round_trip": statistics.median(r["floor_over_round_trip"] or 0 for r in runs),
            "median_line_floor_over_round_trip": statistics.median(r["line_floor_over_round_trip"] or 0 for r in runs),
        }
        p = report["paper"]
        print(
            f"   median: x{p['median_rtf']:.2f} real time (needed >= 5), "
            f"{p['median_command_to_summary_s']:.1f} s command to summary (needed < 60), "
            f"floor/round trip {p['median_floor_over_round_trip']} (needed >= 0.5; "
            f"against the line's own floor {p['median_line_floor_over_round_trip']})"
        )

        raw = tomllib.loads(scenario.resolve("paper").read_text())
        report["rates"] = {}
        print("3. the same job per controller rate", flush=True)
        for hz in (float(v) for v in a.rates.split(",") if v.strip()):
            path = tmp / f"paper-{hz:g}hz.toml"
            raw["run"]["control_rate_hz"] = hz
            path.write_text(_toml(raw))
            r = run_job(str(path), a.duration, tmp, f"rate-{hz:g}")
            m = r.pop("metrics", {})
            r["lost"] = m.get("lost")
            r["violation_s"] = sum(m[ax]["violation_time_s"] for ax in metrics.AXES) if m else None
            report["rates"][f"{hz:g}"] = r
            print(
                f"   {hz:g} Hz: x{r['rtf']} real time, {r['command_to_summary_s']:.1f} s command to summary, "
                f"round trip {r['sim'].get('wait_us_per_frame')} us/frame, lost {r['lost']}, "
                f"outside bounds {r['violation_s']} s (load {r['load']})",
                flush=True,
            )
    text = json.dumps(report, indent=2)
    print(text)
    if a.json:
        Path(a.json).write_text(text)


def _toml(raw: dict) -> str:
    """A minimal TOML writer for the scenario tables (strings, numbers, booleans, lists, inline tables)."""

    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {value(x)}" for k, x in v.items()) + " }"
        return repr(v)

    lines = []
    for table, items in raw.items():
        lines.append(f"[{table}]")
        lines += [f"{k} = {value(v)}" for k, v in items.items()]
        lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
