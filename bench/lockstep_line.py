"""The lockstep line's channels, raw, and the paper run over the line chosen: the acceptance figures.

    .venv/bin/python bench/lockstep_line.py [--n 5000] [--size 150] [--runs 3] [--duration 180] [--json PATH]

Each channel is measured as a ping-pong of ``--size`` bytes (a lockstep frame is 100-200 bytes) between
this process and a child that echoes, both blocking on their receive: a Unix ``SOCK_DGRAM`` and a
``SOCK_SEQPACKET`` socket pair, a pipe pair, the local line itself (:mod:`helisitl.transport.local_line`:
a ``SOCK_SEQPACKET`` connection with its timeouts and peer check, as the simulator and the autopilot use
it), and zenoh over loopback TCP and over its ``unixsock-stream`` link (low-latency transport, express,
FIFO receive, as the zenoh line). Median and p99 in microseconds, with the load average beside them.

Then (``--runs``, 0 for none) ``heli-sitl run --scenario paper`` (lockstep, recorder on, separate
processes) ``--runs`` times for ``--duration`` simulated seconds (``--line``, default auto: the local line):
the real-time factor, the command-to-summary wall time, the pair's round trip per control frame (the
simulator's wait for each answer) against the raw round trip of the local line, and the frame's wall time
broken down: the simulator's own work, the autopilot's work until its answer and after it (from its last
log line), and what is left of the round trip (the channel and the wake-ups); whether the metrics equal the
in-process run's bit for bit; medians over the runs.

zenoh's shared memory is not measured: by default it promotes only payloads of 3 KiB or more, and it still
sends a notification over the link for each, so for a 150-byte frame it is the link's round trip plus the
shared-memory bookkeeping: it saves copies of big payloads, not the wake-ups of small ones.
"""

import argparse
import json
import os
import re
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

WARM = 200


def load() -> list[float]:
    return [round(v, 2) for v in os.getloadavg()]


def percentile(values, q):
    values = sorted(values)
    return values[min(len(values) - 1, int(q * len(values)))]


def _child(*args: str, pass_fds=()) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.Popen([sys.executable, __file__, "--child", *args], env=env, pass_fds=pass_fds)


def _pingpong(send, recv, n: int, size: int) -> dict:
    payload = bytes(size)
    samples = []
    for _ in range(n + WARM):
        t0 = time.perf_counter()
        send(payload)
        recv()
        samples.append(time.perf_counter() - t0)
    samples = samples[WARM:]
    return {"p50_us": round(percentile(samples, 0.5) * 1e6, 1), "p99_us": round(percentile(samples, 0.99) * 1e6, 1),
            "load": load()}  # fmt: skip


def bench_socketpair(kind: int, n: int, size: int) -> dict:
    mine, theirs = socket.socketpair(socket.AF_UNIX, kind)
    child = _child("echo-socket", str(theirs.fileno()), pass_fds=(theirs.fileno(),))
    theirs.close()
    try:
        return _pingpong(mine.send, lambda: mine.recv(4096), n, size)
    finally:
        mine.send(b"stop")
        child.wait(30)
        mine.close()


def bench_pipe(n: int, size: int) -> dict:
    to_r, to_w = os.pipe()
    from_r, from_w = os.pipe()
    child = _child("echo-pipe", str(to_r), str(from_w), pass_fds=(to_r, from_w))
    os.close(to_r)
    os.close(from_w)
    try:
        return _pingpong(lambda p: os.write(to_w, p), lambda: os.read(from_r, 4096), n, size)
    finally:
        os.write(to_w, b"stop")
        child.wait(30)
        os.close(to_w)
        os.close(from_r)


def bench_local_line(n: int, size: int) -> dict:
    """The local line as the simulator (here) and the autopilot (the child) use it."""
    from helisitl.transport.local_line import LocalListener

    with LocalListener("bench") as listener:
        child = _child("echo-line", listener.path)
        try:
            deadline = time.monotonic() + 30
            while (conn := listener.accept()) is None and time.monotonic() < deadline:
                time.sleep(0.001)
            if conn is None:
                raise SystemExit("the echo child did not connect")
            return _pingpong(conn.send, lambda: conn.recv(1.0), n, size)
        finally:
            if conn is not None:
                conn.send(b"stop")
            child.wait(30)


def _zenoh_config(listen=(), connect=()):
    """A bare zenoh session as the lockstep line's (low-latency, loopback, no scouting): bench_bus's."""
    from bench.bench_bus import raw_config

    return raw_config(listen, connect, lowlatency=True)


def bench_zenoh(endpoint: str, n: int, size: int) -> dict:
    import zenoh

    with zenoh.open(_zenoh_config(listen=[endpoint])) as session:
        sub = session.declare_subscriber("linepp/pong", zenoh.handlers.FifoChannel(256))
        pub = session.declare_publisher("linepp/ping", express=True)
        child = _child("echo-zenoh", endpoint)
        try:
            deadline = time.monotonic() + 30
            while not pub.matching_status.matching and time.monotonic() < deadline:
                time.sleep(0.01)
            return _pingpong(pub.put, sub.recv, n, size)
        finally:
            pub.put(b"stop")
            child.wait(30)


def child_main(kind: str, *args: str) -> int:
    if kind == "echo-socket":
        s = socket.socket(fileno=int(args[0]))
        while (p := s.recv(4096)) != b"stop":
            s.send(p)
    elif kind == "echo-pipe":
        r, w = int(args[0]), int(args[1])
        while (p := os.read(r, 4096)) != b"stop":
            os.write(w, p)
    elif kind == "echo-line":
        from helisitl.transport.local_line import connect

        conn = connect(args[0])
        while (p := conn.recv(10.0)) not in (b"stop", None):
            conn.send(p)
        conn.close()
    elif kind == "echo-zenoh":
        import zenoh

        with zenoh.open(_zenoh_config(connect=[args[0]])) as session:
            sub = session.declare_subscriber("linepp/ping", zenoh.handlers.FifoChannel(256))
            pub = session.declare_publisher("linepp/pong", express=True)
            while (p := sub.recv().payload.to_bytes()) != b"stop":
                pub.put(p)
    return 0


def measure(n: int, size: int, zenoh_links: bool = True) -> dict:
    """Every channel's round trip: {name: {p50_us, p99_us, load}}."""
    out = {
        "unix_dgram": bench_socketpair(socket.SOCK_DGRAM, n, size),
        "unix_seqpacket": bench_socketpair(socket.SOCK_SEQPACKET, n, size),
        "pipe": bench_pipe(n, size),
        "local_line": bench_local_line(n, size),
    }
    if zenoh_links:
        from helisitl.transport.config import free_tcp_port

        with tempfile.TemporaryDirectory(prefix="heli-zls-") as tmp:
            out["zenoh_unixsock_stream"] = bench_zenoh(f"unixsock-stream/{tmp}/z.sock", n, size)
        out["zenoh_tcp"] = bench_zenoh(f"tcp/127.0.0.1:{free_tcp_port()}", n, size)
    return out


def autopilot_work(log: Path) -> dict:
    """The autopilot's per-state wall times (us) from its last log line in ``log``."""
    from helisitl.logs.recorder import read_log

    for _, _, entry in read_log(log, topics=["/log/autopilot"]):
        found = re.search(r"per state ([\d.]+) us to the answer, ([\d.]+) us after it", entry.get("message", ""))
        if found:
            return {"to_answer_us": float(found.group(1)), "after_answer_us": float(found.group(2))}
    return {}


HELI_SITL = [sys.executable, "-m", "helisitl.run.cli"]


def run_job(line: str, duration: float | None, tmp: Path, tag: str) -> dict:
    """``heli-sitl run --scenario paper --line LINE`` as a user types it: its figures and metrics."""
    log, mjson = tmp / f"{tag}.mcap", tmp / f"{tag}.json"
    cmd = [*HELI_SITL, "run", "--scenario", "paper", "--line", line, "--log", str(log), "--metrics-json", str(mjson)]
    if duration is not None:
        cmd += ["--duration", repr(duration)]
    t0 = time.monotonic()
    done = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, env=dict(os.environ, PYTHONPATH=str(REPO)))
    wall = time.monotonic() - t0
    achieved = re.search(r"achieved x([\d.]+) real time(?:, (\w+) lockstep line)?", done.stdout)
    sim = re.search(r"heli-sim: (.*)", done.stdout)
    counters = {k: float(v) for v, k in re.findall(r"([\d.]+) (\w+)", sim.group(1))} if sim else {}
    result = {"command_to_summary_s": round(wall, 1), "exit": done.returncode, "sim": counters, "load": load(),
              "rtf": float(achieved.group(1)) if achieved else None, "line": achieved.group(2) if achieved else None,
              "metrics": json.loads(mjson.read_text()) if mjson.exists() else None}  # fmt: skip
    if done.returncode != 0:
        result["stderr"] = done.stderr[-2000:]
    return result


def pair_run(duration: float | None, tmp: Path, tag: str, line: str, raw_us: float, reference) -> dict:
    """One paper run over ``line``, with the frame's breakdown."""
    r = run_job(line, duration, tmp, tag)
    sim = r["sim"]
    frames, wall, wait = sim.get("frames"), sim.get("wall_s"), sim.get("wait_us_per_frame")
    out = {k: r.get(k) for k in ("command_to_summary_s", "rtf", "line", "exit", "load")}
    out["metrics_equal_in_process"] = r.get("metrics") == reference
    if frames and wall and wait:
        frame_us = 1e6 * wall / frames
        ap = autopilot_work(tmp / f"{tag}.mcap")
        out["round_trip_us_per_frame"] = wait
        out["round_trip_over_raw"] = round(wait / raw_us, 2)
        out["frame_us"] = round(frame_us, 1)
        out["breakdown_us"] = {
            "simulator_own": round(frame_us - wait, 1),
            "autopilot_to_answer": ap.get("to_answer_us"),
            "autopilot_after_answer": ap.get("after_answer_us"),
            "round_trip_rest": round(wait - ap.get("to_answer_us", 0.0), 1),
        }
    if r.get("stderr"):
        out["stderr"] = r["stderr"]
    return out


def pair_runs(runs: int, duration: float | None, line: str, raw_us: float) -> dict:
    from helisitl.analysis import metrics
    from helisitl.run import inprocess, scenario

    sc = scenario.load("paper")
    reference = metrics.compute(inprocess.series_from_runlog(inprocess.run(sc, duration=duration)))
    results = []
    with tempfile.TemporaryDirectory(prefix="heli-ll-") as tmp:
        for i in range(runs):
            r = pair_run(duration, Path(tmp), f"paper-{i}", line, raw_us, reference)
            results.append(r)
            print(f"  run {i + 1}: {json.dumps(r)}", flush=True)
    ok = [r for r in results if r.get("rtf")]
    median = {}
    for key in ("rtf", "command_to_summary_s", "round_trip_us_per_frame", "round_trip_over_raw", "frame_us"):
        values = [r[key] for r in ok if r.get(key) is not None]
        median[key] = statistics.median(values) if values else None
    return {"runs": results, "median": median, "raw_local_line_p50_us": raw_us}


def main() -> int:
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        return child_main(*sys.argv[2:])
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=5000, help="round trips per channel")
    ap.add_argument("--size", type=int, default=150, help="bytes per frame")
    ap.add_argument("--no-zenoh", action="store_true", help="the OS channels only")
    ap.add_argument("--runs", type=int, default=3, help="paper runs over the line (0: the channels only)")
    ap.add_argument("--duration", type=float, default=None, help="simulated s of each run (default: 180)")
    ap.add_argument("--line", choices=("auto", "local", "zenoh"), default="auto", help="the runs' --line")
    ap.add_argument("--json", metavar="PATH")
    a = ap.parse_args()
    results = measure(a.n, a.size, zenoh_links=not a.no_zenoh)
    print(f"1. round trip of {a.size} bytes between two Python processes, {a.n} times (median, p99; load average)")
    for name, r in results.items():
        print(f"  {name:24s} {r['p50_us']:8.1f} us  p99 {r['p99_us']:8.1f} us   load {r['load']}")
    report = {"n": a.n, "size": a.size, "channels": results}
    if a.runs > 0:
        print(f"2. heli-sitl run --scenario paper --line {a.line}, lockstep, recorder on, {a.runs} runs", flush=True)
        report["paper"] = pair = pair_runs(a.runs, a.duration, a.line, results["local_line"]["p50_us"])
        m = pair["median"]
        print(f"  median: x{m['rtf']} real time (target >= 25), {m['command_to_summary_s']} s command to summary, "
              f"round trip {m['round_trip_us_per_frame']} us/frame = {m['round_trip_over_raw']} x the raw local line "
              f"(target <= 3), frame {m['frame_us']} us (load {load()})")  # fmt: skip
    if a.json:
        Path(a.json).write_text(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
