"""The live view costs the flight nothing: lockstep paper runs with and without Foxglove clients.

    .venv/bin/python bench/live.py [--duration 360] [--seed 1] [--clients 3] [--pause 30] [--rounds 3]
                                   [--live-rate HZ] [--no-pin] [--clients-anywhere] [--json FILE]

Lockstep paper runs of the real processes (launcher, recorder, autopilot, simulator), the same seed:

- ``none``: no live view at all;
- ``clients``: ``heli-gcs live`` with ``--clients`` Foxglove WebSocket clients (``foxglove.sdk.v1``, each
  in a process of its own) subscribed to every channel it advertises;
- ``paused``: ``heli-gcs live`` with one client that subscribes to everything and is then stopped
  (SIGSTOP) for ``--pause`` wall seconds while the run flies: its socket fills, as a frozen viewer's does.

``--rounds`` pairs of ``none`` and ``clients``, in alternating order (none first, then clients first, ...), then
one ``paused``: a machine that drifts (its caches, its other work) favours neither, and each round's ratio compares
two neighbouring runs. Claims: the real-time factor (simulated s per wall s, the simulator's own ``rtf_run``) with
the clients is within 5 % of ``none`` (the median of the rounds' ratios); the metrics JSON of every run equals
``none``'s (a lockstep run is deterministic, so anything the live view changed would show); no log frame is lost
(the recorder's loss counters in the log's metadata: ``lost``, ``lost_steps`` and ``write_errors`` zero;
``loss_events``, the jumps of any source's sequence number, is shown beside them: it is not zero without a live
view either). Prints a table and the verdicts; exits 1 when a claim fails. The real-time factor is a wall-clock
figure: on a machine shared with other work it is noisy (the table shows the load average at each run's start and
end), and only a quiet machine's figure says anything about 5 %.

The runs are placed as ``heli-sitl run`` places them (the lockstep pair on one CPU, the recorder, the launcher and
``heli-gcs live`` on the others; ``--no-pin`` as ``heli-sitl run --no-pin``). The clients run on this machine, a
viewer's Python and websockets reading each message: they are kept off the pair's CPU, as a viewer elsewhere
would be (``--clients-anywhere`` lets the scheduler put them on it too, which on two cores measures the clients'
CPU, not the live view's cost).

``bench/live.py client URL`` is one client (the benchmark starts them): it prints a JSON line of what it
received (messages by topic) and its CPU seconds when it gets SIGTERM; the table shows each client's messages and
CPU.
"""

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from helisitl.transport import bus as busmod  # noqa: E402

RTF_TOLERANCE = 0.05
LOSS_COUNTERS = ("lost", "lost_steps", "write_errors")  # the vehicle's frames and steps missing, writes refused
READY_S = 120.0  # wall seconds a client may take to connect and subscribe


# -- one client, in its own process ------------------------------------------------------------------------
def client_main(url: str) -> int:
    from websockets.exceptions import ConnectionClosed

    from helisitl.transport.live.client import LiveClient

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    client = None
    while client is None and not stop.is_set():
        try:
            client = LiveClient(url)
        except OSError:
            time.sleep(0.1)
    subscribed: set[str] = set()
    while client is not None and not stop.is_set():
        try:
            fresh = client.subscribe()  # channels are advertised as their first message is published
        except ConnectionClosed:  # the run ended (or the view let a stopped client go): report what came
            break
        if fresh and not subscribed:
            print("subscribed", flush=True)  # the benchmark waits for this line
        subscribed.update(fresh)
        stop.wait(0.2)
    counts = dict(client.counts) if client is not None else {}
    print(json.dumps({"topics": len(subscribed), "messages": sum(counts.values()), "cpu_s": time.process_time(),
                      "counts": counts}), flush=True)  # fmt: skip
    if client is not None:
        client.close()
    return 0


def pair_cpu(pin: bool) -> int | None:
    """The CPU the launcher will give the lockstep pair (the highest one no run holds), or None."""
    from helisitl.run import placement

    chosen = placement.reserve() if pin else None
    if chosen is None:
        return None
    chosen.release()  # the launcher takes the same one a moment later
    return chosen.pair


class Client:
    def __init__(self, url: str, avoid_cpu: int | None = None):
        self.proc = subprocess.Popen([sys.executable, __file__, "client", url], stdout=subprocess.PIPE, text=True)
        if avoid_cpu is not None:
            os.sched_setaffinity(self.proc.pid, set(os.sched_getaffinity(0)) - {avoid_cpu})
        self.ready = threading.Event()
        self.lines: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.strip())
            if line.startswith("subscribed"):
                self.ready.set()

    def finish(self) -> dict:
        self.proc.send_signal(signal.SIGCONT)
        self.proc.terminate()
        try:
            self.proc.wait(30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        time.sleep(0.2)  # the reader thread takes the last line
        tail = [json.loads(x) for x in self.lines if x.startswith("{")]
        return tail[-1] if tail else {"topics": 0, "messages": 0, "cpu_s": float("nan")}


def _pauser(client: Client, pause_s: float, done: threading.Event, report: dict) -> None:
    """SIGSTOP the client once it is subscribed, SIGCONT after ``pause_s`` (or at the run's end)."""
    if not client.ready.wait(READY_S):
        return
    time.sleep(0.5)  # it is receiving
    client.proc.send_signal(signal.SIGSTOP)
    stopped = time.monotonic()
    done.wait(pause_s)
    report["stopped_s"] = time.monotonic() - stopped
    report["ended_while_stopped"] = done.is_set()
    client.proc.send_signal(signal.SIGCONT)


# -- the runs ----------------------------------------------------------------------------------------------
def loss_counters(log: Path) -> dict:
    from helisitl.logs.channels import RECORDER_METADATA
    from helisitl.logs.logread import LogReader

    meta = LogReader(log).metadata.get(RECORDER_METADATA, {})
    return {k: int(meta.get(k, -1)) for k in (*LOSS_COUNTERS, "loss_events")}


def fly(
    kind: str,
    duration: float,
    seed: int,
    clients: int,
    pause_s: float,
    directory: Path,
    pin: bool = True,
    clients_anywhere: bool = False,
    live_rate: str | None = None,
) -> dict:
    from helisitl.run import launcher, scenario

    sc = scenario.load("paper")
    port = busmod.free_tcp_port()
    url = f"ws://127.0.0.1:{port}"
    rate = ["--live-rate", live_rate] if live_rate else []
    live = None if kind == "none" else ["--live", f"127.0.0.1:{port}", *rate]
    avoid = None if clients_anywhere else pair_cpu(pin)
    started = [Client(url, avoid) for _ in range(clients if kind == "clients" else 1 if kind == "paused" else 0)]
    done, pause = threading.Event(), {}
    if kind == "paused":
        threading.Thread(target=_pauser, args=(started[0], pause_s, done, pause), daemon=True).start()
    wall, load = time.monotonic(), os.getloadavg()[0]
    try:
        m, log, pace = launcher.run(sc, "paper", duration=duration, seed=seed, speed=None, quiet=True, udp=None,
                                    log_path=str(directory / f"{kind}.mcap"), live=live, pin=pin)  # fmt: skip
    finally:
        wall = time.monotonic() - wall
        done.set()
        time.sleep(0.1)
        received = [c.finish() for c in started]
        load = (load, os.getloadavg()[0])  # the machine's load (1 min) at the start and the end: noise
    return {"kind": kind, "pair_cpu": avoid, "rtf": pace["rtf"], "wall_s": wall, "load": load, "metrics": m,
            "loss": loss_counters(log), "clients": len(started), "ready": all(c.ready.is_set() for c in started),
            "received": received, **pause}  # fmt: skip


def _metrics_text(m: dict) -> str:
    return json.dumps(m, sort_keys=True, default=str)


def round_ratio(pair: dict) -> float | None:
    """One round's real-time factor with the clients over the one without."""
    none, clients = pair["none"]["rtf"], pair["clients"]["rtf"]
    return clients / none if none and clients else None


def verdicts(runs: dict, rounds: list[dict] | None = None) -> dict:
    """The claims over every run (``runs``: the first round's and the paused one; ``rounds``: all the pairs)."""
    rounds = rounds or [runs]
    every = [r for pair in rounds for r in pair.values()] + [runs["paused"]]
    base = _metrics_text(runs["none"]["metrics"])
    ratios = [round_ratio(pair) for pair in rounds]
    ratio = statistics.median(ratios) if ratios and None not in ratios else None
    return {
        "rtf_within_5pct": ratio is not None and abs(ratio - 1.0) <= RTF_TOLERANCE,
        "rtf_ratio": ratio,
        "rtf_ratios": ratios,
        "metrics_equal": all(_metrics_text(r["metrics"]) == base for r in every),
        "no_frame_lost": all(r["loss"][k] == 0 for r in every for k in LOSS_COUNTERS),
        "clients_subscribed": all(r["ready"] for r in every),
    }


def table(runs: dict, verdict: dict) -> str:
    """One row per run (``runs``: label -> run, the first one the metrics' reference), then the verdicts."""
    rows = [f"{'run':<10} {'clients':>7} {'rtf':>8} {'wall s':>8} {'metrics = none':>15} {'lost':>5} {'seq jumps':>9} "
            f"{'msgs received':>14} {'client cpu s':>12} {'stopped s':>9} {'load':>9}"]  # fmt: skip
    base = _metrics_text(next(iter(runs.values()))["metrics"])
    for label, r in runs.items():
        received = "/".join(str(x["messages"]) for x in r["received"]) or "-"
        cpu = "/".join(f"{x.get('cpu_s', float('nan')):.1f}" for x in r["received"]) or "-"
        stopped = f"{r['stopped_s']:.1f}" if "stopped_s" in r else "-"
        rows.append(f"{label:<10} {r['clients']:>7} {r['rtf'] or float('nan'):>8.3f} {r['wall_s']:>8.1f} "
                    f"{str(_metrics_text(r['metrics']) == base):>15} {sum(r['loss'][k] for k in LOSS_COUNTERS):>5} "
                    f"{r['loss']['loss_events']:>9} {received:>14} {cpu:>12} "
                    f"{stopped:>9} {r['load'][0]:>4.1f}-{r['load'][1]:<4.1f}")  # fmt: skip
    ratio, each = verdict["rtf_ratio"], verdict["rtf_ratios"]
    rounds = ", ".join(f"{x:.3f}" if x else "-" for x in each)
    rows.append(f"rtf with clients / none: {ratio:.3f} (median of the rounds: {rounds})" if ratio
                else "rtf with clients / none: -")  # fmt: skip
    rows += [f"{k}: {v}" for k, v in verdict.items() if k not in ("rtf_ratio", "rtf_ratios")]
    return "\n".join(rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=360.0,
                    help="simulated seconds of each run (long enough for the pause at full speed)")  # fmt: skip
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--clients", type=int, default=3)
    ap.add_argument("--pause", type=float, default=30.0, help="wall seconds the paused client is stopped")
    ap.add_argument("--rounds", type=int, default=3, help="pairs of runs without and with the clients")
    ap.add_argument("--live-rate", help="heli-gcs live --live-rate (messages a wall second per periodic channel)")
    ap.add_argument("--no-pin", dest="pin", action="store_false", help="as heli-sitl run --no-pin")
    ap.add_argument("--clients-anywhere", action="store_true", help="let the clients run on the pair's CPU too")
    ap.add_argument("--json", help="also write the figures here")
    a = ap.parse_args(argv)
    if a.rounds < 1:
        ap.error("--rounds: at least 1")
    rounds = []
    with tempfile.TemporaryDirectory(prefix="bench-live-") as tmp:
        for k in range(a.rounds):  # none first, then clients first, ...: a drift favours neither
            order = ("none", "clients") if k % 2 == 0 else ("clients", "none")
            pair = {kind: fly(kind, a.duration, a.seed, a.clients, a.pause, Path(tmp), a.pin, a.clients_anywhere,
                              a.live_rate) for kind in order}  # fmt: skip
            rounds.append({"none": pair["none"], "clients": pair["clients"]})
        paused = fly("paused", a.duration, a.seed, a.clients, a.pause, Path(tmp), a.pin, a.clients_anywhere,
                     a.live_rate)  # fmt: skip
    runs = {**rounds[0], "paused": paused}
    verdict = verdicts(runs, rounds)
    labelled = {f"{kind}-{k}": r for k, pair in enumerate(rounds, 1) for kind, r in pair.items()}
    print(table({**labelled, "paused": paused}, verdict))
    if runs["paused"].get("ended_while_stopped"):
        print(f"note: the run ended before the client had been stopped {a.pause:g} s "
              f"({runs['paused']['stopped_s']:.1f} s): a longer --duration covers the whole pause")  # fmt: skip
    if a.json:
        Path(a.json).write_text(json.dumps({"runs": runs, "rounds": rounds, "verdicts": verdict}, indent=1,
                                           default=str))  # fmt: skip
    claims = ("rtf_within_5pct", "metrics_equal", "no_frame_lost", "clients_subscribed")
    return 0 if all(verdict[k] for k in claims) else 1


if __name__ == "__main__":
    if sys.argv[1:2] == ["client"]:
        sys.exit(client_main(sys.argv[2]))
    sys.exit(main())
