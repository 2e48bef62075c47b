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
in-process run's bit for bit; medians over the runs. And the CPU each process and thread spent per control
frame over the flight (``cpu_us_per_frame``: utime + stime from /proc, sampled while the run goes, start-up
left out; the main thread apart from zenoh's, and the voluntary context switches, i.e. wake-ups, per frame),
beside the main threads' own count (``main_thread_cpu_us_per_frame``, from the simulator's summary and the
autopilot's last log line): on a loaded machine CPU per frame moves much less than wall time.

``--reference JSON`` compares with a kept in-process metrics file instead of running it; ``--no-channels``
skips the raw channels (the ratio is then to the quiet figure :data:`QUIET_LOCAL_LINE_US`); ``--no-pin``
runs unpinned (the default pins only the pair's main threads on its CPU, their zenoh threads on the others';
``HELI_PIN_SPLIT=0`` in the environment puts every thread of the pair on its CPU: helisitl/run/placement.py).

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
QUIET_LOCAL_LINE_US = 20.3  # the local line's raw round trip measured on a quiet machine (--no-channels)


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
        found = re.search(r"per state ([\d.]+) us to the answer, ([\d.]+) us after it(?:, ([\d.]+) us CPU)?",
                          entry.get("message", ""))  # fmt: skip
        if found:
            out = {"to_answer_us": float(found.group(1)), "after_answer_us": float(found.group(2))}
            if found.group(3):
                out["cpu_us"] = float(found.group(3))  # its main thread's, from the first state to the last
            return out
    return {}


HELI_SITL = [sys.executable, "-m", "helisitl.run.cli"]
TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")
ROLES = (("simulator.process", "simulator"), ("autopilot.process", "autopilot"), ("logcli record", "recorder"),
         ("helisitl.run.cli", "launcher"))  # fmt: skip


def _read(path: str) -> str:
    try:
        with open(path) as f:
            return f.read()
    except OSError:
        return ""


def _descendants(root: int) -> list[int]:
    parent = {}
    for name in os.listdir("/proc"):
        if name.isdigit():
            stat = _read(f"/proc/{name}/stat")
            if stat:
                parent[int(name)] = int(stat.rpartition(")")[2].split()[1])
    out, todo = [], [root]
    while todo:
        pid = todo.pop()
        out.append(pid)
        todo += [p for p, pp in parent.items() if pp == pid]
    return out


def _role(pid: int) -> str | None:
    cmdline = _read(f"/proc/{pid}/cmdline").replace("\0", " ")
    return next((role for needle, role in ROLES if needle in cmdline), None)


class CpuSampler:
    """The CPU time (utime + stime) and voluntary context switches (wake-ups) of every thread of a run's
    processes, sampled from /proc while it runs; :meth:`per_frame` takes the difference over the flight (the
    simulator's last ``wall_s`` seconds), so start-up (imports, compiled code loading) is not counted."""

    def __init__(self, root: int):
        self.root, self.pids, self._scanned = root, [], 0.0
        self.threads = {}  # (role, pid, tid) -> [(monotonic, thread name, cpu s, wake-ups)]
        self.sim_seen = 0.0  # the last instant the simulator was there

    def sample(self) -> None:
        now = time.monotonic()
        if now - self._scanned > 1.0:
            self.pids = [(pid, role) for pid in _descendants(self.root) if (role := _role(pid)) is not None]
            self._scanned = now
        for pid, role in self.pids:
            try:
                tids = os.listdir(f"/proc/{pid}/task")
            except OSError:
                continue
            for tid in tids:
                stat = _read(f"/proc/{pid}/task/{tid}/stat")
                if not stat:
                    continue
                woke = re.search(r"voluntary_ctxt_switches:\s+(\d+)", _read(f"/proc/{pid}/task/{tid}/status"))
                name = stat[stat.index("(") + 1 : stat.rindex(")")]
                fields = stat.rpartition(")")[2].split()
                cpu = (int(fields[11]) + int(fields[12])) * TICK_S
                self.threads.setdefault((role, pid, int(tid)), []).append(
                    (now, name, cpu, int(woke.group(1)) if woke else 0)
                )
                if role == "simulator":
                    self.sim_seen = now

    def per_frame(self, frames: float, wall_s: float) -> dict:
        """{role: {"main_us", "threads_us", "wakeups", "by_thread": {name: us}}} per control frame over the
        flight."""
        start = self.sim_seen - wall_s
        out = {}
        for (role, pid, tid), samples in self.threads.items():
            before = [s for s in samples if s[0] <= start]
            upto = [s for s in samples if s[0] <= self.sim_seen]
            if not upto:
                continue
            first = before[-1] if before else (0, "", 0.0, 0)
            _, name, cpu, woke = upto[-1]
            cpu, woke = cpu - first[2], woke - first[3]
            r = out.setdefault(role, {"main_us": 0.0, "threads_us": 0.0, "wakeups": 0.0, "by_thread": {}})
            key = "main" if tid == pid else name
            r["main_us" if tid == pid else "threads_us"] += 1e6 * cpu / frames
            r["wakeups"] += woke / frames
            if cpu > 0:
                r["by_thread"][key] = round(r["by_thread"].get(key, 0.0) + 1e6 * cpu / frames, 1)
        for r in out.values():
            for k in ("main_us", "threads_us", "wakeups"):
                r[k] = round(r[k], 2)
        return out


def sampled_run(cmd: list[str]) -> tuple[subprocess.CompletedProcess, CpuSampler, float]:
    """Run ``cmd`` from the repository with its processes' CPU sampled from /proc (every 50 ms) as it runs:
    (what it did, the sampler, wall seconds from the command to its exit)."""
    t0 = time.monotonic()
    env = dict(os.environ, PYTHONPATH=str(REPO))
    with subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env) as proc:
        sampler = CpuSampler(proc.pid)
        while proc.poll() is None:
            sampler.sample()
            time.sleep(0.05)
        stdout, stderr = proc.communicate()
    return subprocess.CompletedProcess(cmd, proc.returncode, stdout, stderr), sampler, time.monotonic() - t0


def run_job(line: str, duration: float | None, tmp: Path, tag: str, pin: bool = True) -> dict:
    """``heli-sitl run --scenario paper --line LINE`` as a user types it: its figures and metrics."""
    log, mjson = tmp / f"{tag}.mcap", tmp / f"{tag}.json"
    cmd = [*HELI_SITL, "run", "--scenario", "paper", "--line", line, "--log", str(log), "--metrics-json", str(mjson)]
    if not pin:
        cmd.append("--no-pin")
    if duration is not None:
        cmd += ["--duration", repr(duration)]
    done, sampler, wall = sampled_run(cmd)
    achieved = re.search(r"achieved x([\d.]+) real time(?:, (\w+) lockstep line)?", done.stdout)
    sim = re.search(r"heli-sim: (.*)", done.stdout)
    counters = {k: float(v) for v, k in re.findall(r"([\d.]+) (\w+)", sim.group(1))} if sim else {}
    result = {"command_to_summary_s": round(wall, 1), "exit": done.returncode, "sim": counters, "load": load(),
              "rtf": float(achieved.group(1)) if achieved else None, "line": achieved.group(2) if achieved else None,
              "metrics": json.loads(mjson.read_text()) if mjson.exists() else None}  # fmt: skip
    if counters.get("frames"):
        result["cpu_us_per_frame"] = sampler.per_frame(counters["frames"], counters.get("wall_s", 0.0))
    if done.returncode != 0:
        result["stderr"] = done.stderr[-2000:]
    return result


def pair_run(duration: float | None, tmp: Path, tag: str, line: str, raw_us: float, reference, pin=True) -> dict:
    """One paper run over ``line``, with the frame's breakdown."""
    r = run_job(line, duration, tmp, tag, pin)
    sim = r["sim"]
    frames, wall, wait = sim.get("frames"), sim.get("wall_s"), sim.get("wait_us_per_frame")
    out = {k: r.get(k) for k in ("command_to_summary_s", "rtf", "line", "exit", "load", "cpu_us_per_frame")}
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
        out["main_thread_cpu_us_per_frame"] = {"simulator": sim.get("cpu_us_per_frame"), "autopilot": ap.get("cpu_us")}
    if r.get("stderr"):
        out["stderr"] = r["stderr"]
    return out


def pair_runs(runs: int, duration: float | None, line: str, raw_us: float, reference_path=None, pin=True) -> dict:
    from helisitl.analysis import metrics
    from helisitl.run import inprocess, scenario

    if reference_path:  # the in-process run's metrics JSON of that duration, kept from an earlier run
        reference = json.loads(Path(reference_path).read_text())
    else:
        sc = scenario.load("paper")
        reference = metrics.compute(inprocess.series_from_runlog(inprocess.run(sc, duration=duration)))
    results = []
    with tempfile.TemporaryDirectory(prefix="heli-ll-") as tmp:
        for i in range(runs):
            r = pair_run(duration, Path(tmp), f"paper-{i}", line, raw_us, reference, pin)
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
    ap.add_argument("--reference", metavar="JSON", help="the in-process metrics to compare with (default: run it)")
    ap.add_argument("--no-channels", action="store_true", help="skip the raw channels (the paper runs only)")
    ap.add_argument("--no-pin", action="store_true", help="the runs' --no-pin (HELI_PIN_SPLIT: see above)")
    a = ap.parse_args()
    if a.no_channels:  # the ratio then is to the last quiet measurement of the local line
        results = {"local_line": {"p50_us": QUIET_LOCAL_LINE_US}}
    else:
        results = measure(a.n, a.size, zenoh_links=not a.no_zenoh)
        print(f"1. round trip of {a.size} bytes between two Python processes, {a.n} times (median, p99; load)")
        for name, r in results.items():
            print(f"  {name:24s} {r['p50_us']:8.1f} us  p99 {r['p99_us']:8.1f} us   load {r['load']}")
    report = {"n": a.n, "size": a.size, "channels": results}
    if a.runs > 0:
        print(f"2. heli-sitl run --scenario paper --line {a.line}, lockstep, recorder on, {a.runs} runs", flush=True)
        report["paper"] = pair = pair_runs(a.runs, a.duration, a.line, results["local_line"]["p50_us"], a.reference,
                                              pin=not a.no_pin)  # fmt: skip
        m = pair["median"]
        print(f"  median: x{m['rtf']} real time (target >= 25), {m['command_to_summary_s']} s command to summary, "
              f"round trip {m['round_trip_us_per_frame']} us/frame = {m['round_trip_over_raw']} x the raw local line "
              f"(target <= 3), frame {m['frame_us']} us (load {load()})")  # fmt: skip
    if a.json:
        Path(a.json).write_text(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
