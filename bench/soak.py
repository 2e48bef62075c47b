"""Soak: simulated hours of ``heli-sitl run`` at full speed with clients attached, every process sampled.

    python bench/soak.py [--hours H] [--period S] [--out DIR]

One lockstep hover of ``H`` simulated hours (default 1) with the UDP bridge open, and beside it:

- a ground station on the bus (``station``) that loads the scenario's boundaries and trajectory again every
  ``--every`` simulated seconds (the same values, each acknowledged: the flight is unchanged, the services
  and the station's subscriptions work all along);
- a telemetry reader on the bus (``reader``: ``heli-gcs watch --lines``);
- a MAVLink client of the UDP bridge (``udp-client``: gcs.transport.MavutilTransport, polled, counting).

Every ``--period`` wall seconds the resident memory (VmRSS), open file descriptors and threads of the launcher,
its children and the three clients are read from /proc, with the simulated time (the simulator's SYSTEM_TIME,
read here off the bus). Written to DIR: ``soak.json`` (every sample), ``soak.md`` (per process: at the first
simulated minute, at the end, the growth) and ``soak.png`` (the three against simulated time). The bound, the
issue's acceptance: after the first simulated minute and in flight no process grows by more than 5 MB (its
peak), nor by one file descriptor or thread (its last value); the launcher's memory is held to it up to its
exit (its scoring included). Exit status 0 within it, 1 beyond it, 2 when the run failed.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

RSS_BOUND_KB = 5 * 1024
FIRST_MINUTE_S = 60.0
ROLES = {"helisitl.logs.logcli": "recorder", "autopilot.process": "autopilot", "simulator.process": "simulator",
         "helisitl.logs.logscore": "scoring", "gcs.cli": "live"}  # fmt: skip


# -- /proc ------------------------------------------------------------------------------------------------


def usage(pid: int) -> dict | None:
    """VmRSS (kB), threads and open file descriptors of ``pid``; None once it is gone."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
        fds = len(os.listdir(f"/proc/{pid}/fd"))
    except OSError:
        return None
    fields = dict(line.split(":", 1) for line in status.splitlines() if ":" in line)
    try:
        return {"rss_kb": int(fields["VmRSS"].split()[0]), "threads": int(fields["Threads"]), "fds": fds}
    except (KeyError, ValueError):
        return None  # a zombie has no VmRSS


def children(pid: int) -> list[int]:
    out = []
    try:
        for task in os.listdir(f"/proc/{pid}/task"):
            out += [int(p) for p in Path(f"/proc/{pid}/task/{task}/children").read_text().split()]
    except OSError:
        pass
    return out


def descendants(pid: int) -> list[int]:
    todo, seen = [pid], []
    while todo:
        p = todo.pop()
        seen.append(p)
        todo += children(p)
    return seen


def argv_of(pid: int) -> list[str]:
    try:
        return [a.decode() for a in Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0") if a]
    except OSError:
        return []


def role_of(pid: int) -> str | None:
    argv = argv_of(pid)
    for module, role in ROLES.items():
        if module in argv:
            return role
    return None


# -- the clients (each runs as ``soak.py --role NAME``) ------------------------------------------------------


def role_station(url: str, every: float, scenario: str) -> None:
    from gcs import Vehicle
    from helisitl.run.bringup import load_scenario
    from helisitl.run.scenario import load

    sc = load(scenario)
    updates = 0
    with Vehicle.connect(url) as vehicle:
        # the flight first: the launcher loads the scenario with the same ground-station ids before it starts
        while (vehicle.time() or 0.0) < 1.0:
            vehicle.pump()
            time.sleep(0.1)
        while True:
            load_scenario(vehicle, sc)  # boundaries then trajectory, each acknowledged
            updates += 1
            print(f"updates {updates} at {vehicle.time() or 0.0:.1f}", flush=True)
            vehicle.sleep(every)


def role_udp_client(url: str) -> None:
    from gcs.transport import MavutilTransport

    link = MavutilTransport(url)
    count, last = 0, time.monotonic()
    while True:
        count += len(link.poll())
        if time.monotonic() - last >= 1.0:
            last = time.monotonic()
            link.conn.mav.heartbeat_send(18, 8, 0, 0, 0)  # as MavutilTransport's first: not a GCS
            print(f"messages {count}", flush=True)
        time.sleep(0.02)


# -- the run ---------------------------------------------------------------------------------------------


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def find_bus(launcher: int, timeout: float = 180.0) -> tuple[str, str]:
    """(run id, hub endpoint) from the recorder child's command line."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for pid in children(launcher):
            argv = argv_of(pid)
            if "helisitl.logs.logcli" in argv and "--run-id" in argv and "--connect" in argv:
                return argv[argv.index("--run-id") + 1], argv[argv.index("--connect") + 1]
        time.sleep(0.2)
    raise SystemExit("soak: the launcher started no recorder")


class SimClock:
    """The simulated time, off the bus (the simulator's SYSTEM_TIME), in a thread."""

    def __init__(self, run_id: str, endpoint: str):
        from gcs.transport import SimulatorClock
        from helisitl.transport import bus as busmod

        self._bus = busmod.Bus(run_id, 255, 191, "soak-clock", busmod.BusConfig(connect=(endpoint,)))
        self._clock = SimulatorClock(self._bus)
        self.t = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.wait(0.1):
            ticks = self._clock.drain()
            if ticks:
                self.t = max(self.t, ticks[-1].time_unix_usec * 1e-6)

    def close(self):
        self._stop.set()
        self._thread.join(2)
        self._clock.close()
        self._bus.close()


def spawn_role(out: Path, name: str, *args: str) -> subprocess.Popen:
    log = open(out / f"{name}.out", "w")
    return subprocess.Popen([sys.executable, __file__, "--role", name, *args], stdout=log, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL)  # fmt: skip


def last_count(path: Path, word: str) -> int:
    lines = [ln for ln in path.read_text(errors="replace").splitlines() if ln.startswith(word + " ")]
    return int(lines[-1].split()[1]) if lines else 0


def soak(hours: float, period: float, out: Path, every: float, scenario: str) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    duration = hours * 3600.0
    udp = free_udp_port()
    launcher = subprocess.Popen([sys.executable, "-m", "helisitl.run.cli", "run", "--scenario", scenario,
                                 "--duration", f"{duration:g}", "--log", str(out / "soak.mcap"),
                                 "--udp", f"udpin:127.0.0.1:{udp}"], stdout=open(out / "launcher.out", "w"),
                                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)  # fmt: skip
    run_id, endpoint = find_bus(launcher.pid)
    url = f"zenoh:{run_id}@{endpoint}"
    clients = {
        "station": spawn_role(out, "station", url, str(every), scenario),
        "udp-client": spawn_role(out, "udp-client", f"udpout:127.0.0.1:{udp}"),
    }
    clock = SimClock(run_id, endpoint)
    # the reader once the vehicle flies: `heli-gcs watch` gives up on a HEARTBEAT not heard in 50 wall s, and a
    # loaded machine can take longer than that to start the simulator and the autopilot
    deadline = time.monotonic() + 300.0
    while clock.t <= 0.0 and launcher.poll() is None and time.monotonic() < deadline:
        time.sleep(0.2)
    clients["reader"] = subprocess.Popen([sys.executable, "-m", "gcs.cli", "--connect", url, "watch", "--lines"],
                                         stdout=open(out / "reader.out", "w"), stderr=subprocess.STDOUT,
                                         stdin=subprocess.DEVNULL)  # fmt: skip
    series: dict[int, dict] = {}  # pid -> {"name", "samples": [...]}
    t0 = time.monotonic()
    sim_done = False
    try:
        while launcher.poll() is None:
            now, sim_t = time.monotonic() - t0, clock.t
            pids = {p: role_of(p) for p in descendants(launcher.pid)[1:]}
            pids[launcher.pid] = "launcher"
            if not sim_done:
                pids.update({c.pid: name for name, c in clients.items()})
            for pid, name in pids.items():
                u = usage(pid)
                if name is None or u is None:
                    continue
                entry = series.setdefault(pid, {"name": name, "pid": pid, "samples": []})
                entry["samples"].append(
                    {"wall_s": round(now, 2), "sim_s": round(sim_t, 3), "flying": not sim_done, **u}
                )
            if not sim_done and not any(r == "simulator" for r in pids.values()) and sim_t > 0:
                sim_done = True  # the flight is over: the clients go before the launcher stops and scores
                for c in clients.values():
                    c.send_signal(signal.SIGINT)
            time.sleep(period)
    finally:
        for c in clients.values():
            if c.poll() is None:
                c.send_signal(signal.SIGINT)
            try:
                c.wait(10)
            except subprocess.TimeoutExpired:
                c.kill()
        clock.close()
    return figures(series, launcher.returncode, clock.t, duration, out)


def growth(samples: list[dict], key: str, end_s: float, whole: bool = False) -> tuple[int | None, ...]:
    """(value at the first simulated minute, last value, growth) of one process in flight, up to the last
    simulated second (the stops after it start and end threads) or, ``whole``, to its exit (the launcher's
    memory through its scoring). Memory grows by its peak over the first value; descriptors and threads by
    their last value over the first (one opened and closed between two samples is not growth)."""
    after = [s[key] for s in samples
             if s["sim_s"] >= FIRST_MINUTE_S and (whole or (s["flying"] and s["sim_s"] < end_s - 1.0))]  # fmt: skip
    if len(after) < 2:
        return None, None, None
    return after[0], after[-1], (max(after) if key == "rss_kb" else after[-1]) - after[0]


def figures(series: dict, status: int, sim_t: float, duration: float, out: Path) -> dict:
    processes = []
    within = status == 0
    for entry in series.values():
        judged = entry["name"] not in ("scoring",)  # a short-lived child: it has no first minute
        row = {**entry}
        for key in ("rss_kb", "fds", "threads"):
            whole = key == "rss_kb" and entry["name"] == "launcher"
            first, last, rise = growth(entry["samples"], key, sim_t, whole)
            row[key] = {"at_minute": first, "end": last, "growth": rise}
            bound = RSS_BOUND_KB if key == "rss_kb" else 0
            if judged and rise is not None and rise > bound:
                within = False
        processes.append(row)
    station, reader, udp = (out / "station.out", out / "reader.out", out / "udp-client.out")
    result = {
        "launcher_status": status,
        "simulated_s": sim_t,
        "duration_s": duration,
        "within_bounds": within,
        "bounds": {"rss_kb": RSS_BOUND_KB, "fds": 0, "threads": 0, "after_s": FIRST_MINUTE_S},
        "station": {"updates": last_count(station, "updates")},
        "reader": {"messages": len(reader.read_text(errors="replace").splitlines())},
        "udp_client": {"messages": last_count(udp, "messages")},
        "processes": processes,
    }
    (out / "soak.json").write_text(json.dumps(result, indent=1))
    (out / "soak.md").write_text(table(result))
    plot(result, out / "soak.png")
    return result


def table(result: dict) -> str:
    head = ("| process | RSS at 1 min (MB) | RSS end (MB) | RSS growth (MB) | fds at 1 min / end / growth "
            "| threads at 1 min / end / growth |\n|---|---|---|---|---|---|\n")  # fmt: skip
    rows = []
    for p in result["processes"]:
        r, f, t = p["rss_kb"], p["fds"], p["threads"]

        def mb(v):
            return "-" if v is None else f"{v / 1024:.1f}"

        cells = [
            p["name"],
            mb(r["at_minute"]),
            mb(r["end"]),
            mb(r["growth"]),
            f"{f['at_minute']} / {f['end']} / {f['growth']}",
            f"{t['at_minute']} / {t['end']} / {t['growth']}",
        ]
        rows.append("| " + " | ".join(cells) + " |")
    verdict = "within" if result["within_bounds"] else "BEYOND"
    return (f"soak: {result['simulated_s']:.0f} of {result['duration_s']:.0f} simulated s, launcher exit "
            f"{result['launcher_status']}; station updates {result['station']['updates']}, reader lines "
            f"{result['reader']['messages']}, UDP client messages {result['udp_client']['messages']}; {verdict} the "
            f"bounds (after {FIRST_MINUTE_S:g} simulated s: RSS <= {RSS_BOUND_KB // 1024} MB, fds and threads 0)\n\n"
            + head + "\n".join(rows) + "\n")  # fmt: skip


def plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(10, 10), sharex=True)
    for p in result["processes"]:
        sim = [s["sim_s"] / 60 for s in p["samples"]]
        for ax, key, scale in zip(axes, ("rss_kb", "fds", "threads"), (1 / 1024, 1, 1), strict=True):
            ax.plot(sim, [s[key] * scale for s in p["samples"]], label=p["name"], drawstyle="steps-post")
    for ax, label in zip(axes, ("resident memory (MB)", "open file descriptors", "threads"), strict=True):
        ax.set_ylabel(label)
        ax.axvline(FIRST_MINUTE_S / 60, color="grey", lw=0.8, ls="--")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper left", fontsize=8, ncol=4)
    axes[-1].set_xlabel("simulated time (min); the scoring after the flight at its end")
    fig.suptitle(f"soak: {result['simulated_s'] / 3600:.2f} simulated h, every process of the run")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=1.0, help="simulated hours (default 1)")
    ap.add_argument("--period", type=float, default=5.0, help="wall seconds between samples (default 5)")
    ap.add_argument("--every", type=float, default=30.0, help="simulated s between the station's updates")
    ap.add_argument("--scenario", default="hover")
    ap.add_argument("--out", type=Path, default=Path("bench/results/soak"))
    ap.add_argument("--role", help=argparse.SUPPRESS)
    ap.add_argument("rest", nargs="*", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.role is not None:
        signal.signal(signal.SIGINT, lambda *_: sys.exit(0))
        if a.role == "station":
            role_station(a.rest[0], float(a.rest[1]), a.rest[2])
        elif a.role == "udp-client":
            role_udp_client(a.rest[0])
        return 0
    if not a.hours > 0 or not a.period > 0:
        ap.error("--hours and --period must be positive")
    result = soak(a.hours, a.period, a.out, a.every, a.scenario)
    print(table(result))
    if result["launcher_status"] != 0:
        return 2
    return 0 if result["within_bounds"] else 1


if __name__ == "__main__":
    sys.exit(main())
