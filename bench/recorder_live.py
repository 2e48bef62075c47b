"""The live recorder's CPU per control frame in the paper run, and whether its log gives the run's metrics.

    .venv/bin/python bench/recorder_live.py [--duration 60] [--runs 1] [--py-spy OUT] [--keep DIR]

Runs ``heli-sitl run --scenario paper`` (lockstep, recorder on, separate processes) as a user types it and
samples every thread of the recorder (``heli-log record``) from /proc while it goes (utime + stime, the
flight only: :class:`bench.lockstep_line.CpuSampler`), then prints per control frame: the recorder's main
thread (decoding, checks, the MCAP writer, compression) and zenoh's threads (delivery into its
subscription), the same for the pair and the launcher beside it, the recorder's own stats (the backlog it
queued at most, its RSS at the end) and whether ``heli-log metrics LOG --json`` equals the run's
``--metrics-json`` bit for bit. CPU microseconds, not wall time: the machine is shared and wall time moves
with the load. ``--py-spy OUT`` also samples the recorder with py-spy (raw, folded stacks) when it is
installed. The median over ``--runs``.
"""

import argparse
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from lockstep_line import HELI_SITL, CpuSampler, load  # noqa: E402


def _recorder_pid(sampler: CpuSampler) -> int | None:
    return next((pid for pid, role in sampler.pids if role == "recorder"), None)


def recorder_metadata(log: Path) -> dict:
    """The recorder's own counts from the log (backlog_max, rss_peak_mb where it writes them)."""
    from mcap.reader import make_reader

    try:
        with open(log, "rb") as f:
            for record in make_reader(f).iter_metadata():
                if record.name == "heli-sitl.recorder":
                    keep = ("frames", "json", "backlog_max", "rss_peak_mb", "cpu_s", "process_cpu_s", "wall_s", "lost")
                    return {k: record.metadata[k] for k in keep if k in record.metadata}
    except Exception as exc:  # noqa: BLE001 - a bench: say it and go on
        return {"error": str(exc)}
    return {}


def one_run(duration: float, tmp: Path, tag: str, py_spy: str | None, repo: Path = REPO) -> dict:
    log, mjson = tmp / f"{tag}.mcap", tmp / f"{tag}.json"
    cmd = [*HELI_SITL, "run", "--scenario", "paper", "--log", str(log), "--metrics-json", str(mjson),
           "--duration", repr(duration)]  # fmt: skip
    env = dict(os.environ, PYTHONPATH=str(repo))
    spy = None
    with subprocess.Popen(cmd, cwd=repo, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env) as proc:
        sampler = CpuSampler(proc.pid)
        while proc.poll() is None:
            sampler.sample()
            if py_spy and spy is None and (pid := _recorder_pid(sampler)) is not None:
                spy = subprocess.Popen([py_spy, "record", "--pid", str(pid), "--format", "raw", "--threads",
                                        "--rate", "200", "--output", f"{tmp / tag}.folded"],
                                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
            time.sleep(0.05)
        stdout, stderr = proc.communicate()
    if spy is not None:
        spy.wait(30)
    sim = re.search(r"heli-sim: (.*)", stdout)
    counters = {k: float(v) for v, k in re.findall(r"([\d.]+) (\w+)", sim.group(1))} if sim else {}
    achieved = re.search(r"achieved x([\d.]+) real time", stdout)
    out = {"exit": proc.returncode, "rtf": float(achieved.group(1)) if achieved else None, "load": load()}
    if counters.get("frames"):
        out["cpu_us_per_frame"] = sampler.per_frame(counters["frames"], counters.get("wall_s", 0.0))
    out["recorder"] = recorder_metadata(log)
    if log.exists() and mjson.exists():
        from_log = subprocess.run([*HELI_SITL[:2], "helisitl.logs.logcli", "metrics", str(log), "--json"], cwd=REPO,
                                  capture_output=True, text=True, env=env)  # fmt: skip
        out["metrics_from_log"] = json.loads(from_log.stdout) if from_log.stdout else None
        out["metrics_equal_log"] = out["metrics_from_log"] == json.loads(mjson.read_text())
        out["log_mb"] = round(log.stat().st_size / 1e6, 1)
    if proc.returncode != 0:
        out["stderr"] = stderr[-2000:]
    return out


def summary(runs: list, label: str) -> None:
    rec = [r["cpu_us_per_frame"]["recorder"] for r in runs if "recorder" in r.get("cpu_us_per_frame", {})]
    if not rec:
        print(f"{label}no recorder figures")
        return
    sim = [r["cpu_us_per_frame"]["simulator"]["main_us"] for r in runs if "simulator" in r["cpu_us_per_frame"]]
    main_us = statistics.median(r["main_us"] for r in rec)
    threads_us = statistics.median(r["threads_us"] for r in rec)
    backlog = [r["recorder"].get("backlog_max") for r in runs]
    rss = [r["recorder"].get("rss_peak_mb") for r in runs]
    print(f"{label}recorder CPU per control frame (median of {len(rec)}): main thread {main_us:.1f} us, "
          f"zenoh threads {threads_us:.1f} us (the simulator's main thread {statistics.median(sim):.1f} us, "
          f"for the load); rtf {[r['rtf'] for r in runs]}; backlog (samples) {backlog}, peak RSS (MB) {rss}; "
          f"metrics from the log equal: {[r.get('metrics_equal_log') for r in runs]}")  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--py-spy", default=shutil.which("py-spy"), help="py-spy binary (default: on PATH)")
    ap.add_argument("--no-py-spy", action="store_true")
    ap.add_argument("--keep", help="keep the logs (and py-spy's stacks) in this folder")
    ap.add_argument("--json", help="write the results here")
    ap.add_argument("--against", type=Path, help="another checkout (e.g. main's) run in turn with this one: A/B")
    a = ap.parse_args()
    tmp = Path(a.keep) if a.keep else Path(tempfile.mkdtemp(prefix="recorder-live-"))
    tmp.mkdir(parents=True, exist_ok=True)
    spy = None if a.no_py_spy else a.py_spy
    runs, others = [], []
    for i in range(a.runs):  # in turn, so both see the same load
        if a.against:
            others.append(one_run(a.duration, tmp, f"against{i}", None, a.against.resolve()))
        runs.append(one_run(a.duration, tmp, f"run{i}", spy))
    for r in runs + others:
        print(json.dumps({k: v for k, v in r.items() if k != "metrics_from_log"}, indent=1))
    if others:
        summary(others, f"{a.against}: ")
        same = [
            r.get("metrics_from_log") == o.get("metrics_from_log") is not None
            for r, o in zip(runs, others, strict=True)
        ]
        print(f"metrics from the logs of the two checkouts equal: {same}")
    summary(runs, "this checkout: " if others else "")
    if a.json:
        Path(a.json).write_text(json.dumps({"runs": runs, "against": others}, indent=1))
    if not a.keep:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0 if all(r["exit"] == 0 for r in runs) else 1


if __name__ == "__main__":
    sys.exit(main())
