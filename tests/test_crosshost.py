"""The stack across hosts, on real network links: three Linux network namespaces made by the test (the world,
the autopilot, and between them the router, the recorder and a ground station bringing the vehicle up), joined
by veth pairs in a star with addresses that exist only inside them and no forwarding, so the world and the
autopilot reach each other only through ``heli-sitl router``. Every process is a zenoh client of it, with
user/password authentication. The flight equals the loopback run of ``heli-sitl run`` bit for bit (metrics JSON),
and so does a flight whose autopilot link goes down for 2 s or carries 5 ms each way (netem); a link down for
longer than the lockstep allows ends both sides with an error naming it. Skipped where namespaces cannot be
made (not root, no ip(8)).

Run as a module (``python -m tests.test_crosshost bring-up ...``) this file is the ground station of the middle
namespace: the bring-up of ``heli-sitl run`` (:func:`helisitl.run.bringup.bring_up_vehicle`'s steps) as a client
of the router, then the simulator's clock on stdout.
"""

from __future__ import annotations

import itertools
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from helisitl.protocol.constants import EXIT_TIMEOUT, SIM_COMPID
from helisitl.run import guard
from helisitl.run.supervisor import kill_group

SCENARIO, DURATION = "hover", 3.0  # a few simulated seconds: the suite's time is bounded
PORT = 7447  # every namespace has its own ports: no other test can hold it
WORLD_NET, PILOT_NET = "169.254.71", "169.254.72"  # link-local, and only inside the namespaces
USER, PASSWORD = "heli", "crosshost-secret"
LONG_DOWN_S = 9.0  # beyond the simulator's 10 re-sends of 0.5 s and the autopilot's --link-timeout
LINK_TIMEOUT_S = 5.0


def _cannot_make_namespaces() -> str | None:
    if not sys.platform.startswith("linux"):
        return "network namespaces are Linux's"
    if os.geteuid() != 0:
        return "making network namespaces needs root"
    if shutil.which("ip") is None:
        return "no ip(8) to make network namespaces with"
    probe = f"hxprobe{os.getpid()}"
    made = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True, timeout=30)
    subprocess.run(["ip", "netns", "del", probe], capture_output=True, timeout=30)
    return None if made.returncode == 0 else f"ip netns add failed: {made.stderr.strip()}"


if __name__ != "__main__":
    _why = _cannot_make_namespaces()
    if _why is not None:
        pytest.skip(f"across hosts: {_why}", allow_module_level=True)
    pytestmark = [pytest.mark.slow, pytest.mark.timeout(400)]

_counter = itertools.count()


def ip(*args: str) -> None:
    done = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)
    if done.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {done.stderr.strip()}")


class Star:
    """Three namespaces, ``world`` and ``pilot`` each on a veth to ``middle`` (the router's), no forwarding; the
    processes started in them, killed (their groups) before the namespaces go."""

    def __init__(self, directory: Path):
        tag = f"{os.getpid()}{next(_counter)}"
        self.world, self.pilot, self.middle = (f"hx{tag}{k}" for k in "wam")
        self.pilot_dev, self.pilot_peer = f"hxa{tag}", f"hxr{tag}a"  # interface names: at most 15 characters
        self.router_world, self.router_pilot = f"{WORLD_NET}.2", f"{PILOT_NET}.2"
        self.directory, self.procs, self.made = directory, [], []
        self.run_id = f"hosts-{tag}"

    def make(self) -> None:
        for ns in (self.world, self.pilot, self.middle):
            ip("netns", "add", ns)
            self.made.append(ns)
            ip("-n", ns, "link", "set", "lo", "up")
        links = ((self.world, f"hxw{self.world[2:-1]}", f"hxr{self.world[2:-1]}w", WORLD_NET),
                 (self.pilot, self.pilot_dev, self.pilot_peer, PILOT_NET))  # fmt: skip
        for ns, dev, peer, net in links:
            ip("link", "add", dev, "netns", ns, "type", "veth", "peer", "name", peer, "netns", self.middle)
            ip("-n", ns, "addr", "add", f"{net}.1/30", "dev", dev)
            ip("-n", self.middle, "addr", "add", f"{net}.2/30", "dev", peer)
            ip("-n", ns, "link", "set", dev, "up")
            ip("-n", self.middle, "link", "set", peer, "up")
        subprocess.run(["ip", "netns", "exec", self.middle, "sysctl", "-qw", "net.ipv4.ip_forward=0"], check=True,
                       capture_output=True, timeout=30)  # fmt: skip

    def close(self) -> None:
        for proc in self.procs:
            kill_group(proc)
        for ns in self.made:
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=30)

    def start(self, ns: str, name: str, *argv: str) -> subprocess.Popen:
        """``python -m helisitl.run.guard ARGV`` in namespace ``ns`` (killed with this process), output in
        ``directory/NAME.out``."""
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path), guard.PARENT_ENV: str(os.getpid())}
        with open(self.directory / f"{name}.out", "w") as out:
            proc = subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, "-m", "helisitl.run.guard", *argv],
                                    stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT, env=env,
                                    process_group=0, text=True)  # fmt: skip
        self.procs.append(proc)
        return proc

    def output(self, name: str) -> str:
        return (self.directory / f"{name}.out").read_text(errors="replace")

    def client(self, router: str, port: int = PORT) -> list[str]:
        return ["--run-id", self.run_id, "--bus-mode", "client", "--no-listen", "--connect", f"tcp/{router}:{port}",
                "--bus-user", USER, "--bus-password", PASSWORD]  # fmt: skip

    def link(self, up: bool) -> None:
        """The autopilot's veth up or down."""
        ip("-n", self.pilot, "link", "set", self.pilot_dev, "up" if up else "down")


@pytest.fixture
def star(tmp_path):
    s = Star(tmp_path)
    try:
        s.make()
        yield s
    finally:
        s.close()


def _wait_for(predicate, what: str, timeout: float, procs=()) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        for p in procs:
            if p.poll() is not None:
                raise AssertionError(f"{what}: a process exited first ({p.args[3:8]}: {p.returncode})")
        if time.monotonic() > deadline:
            raise AssertionError(f"{what}: not within {timeout} s")
        time.sleep(0.05)


def _metrics(log: Path) -> dict:
    done = subprocess.run([sys.executable, "-m", "helisitl.logs.logcli", "metrics", str(log), "--json"],
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


@pytest.fixture(scope="module")
def loopback_metrics(tmp_path_factory) -> dict:
    """The same scenario and seed flown by ``heli-sitl run`` on loopback: its log's metrics."""
    log = tmp_path_factory.mktemp("loopback") / "run.mcap"
    done = subprocess.run([sys.executable, "-m", "helisitl.run.cli", "run", "--scenario", SCENARIO, "--duration",
                           str(DURATION), "--log", str(log)], capture_output=True, text=True, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    return _metrics(log)


class Flight:
    """Router, recorder and ground station in the middle, the autopilot and the simulator on their hosts."""

    def __init__(self, star: Star, autopilot_args: tuple[str, ...] = (), pilot_port: int = PORT):
        self.star, self.log = star, star.directory / "crosshost.mcap"
        auth = star.directory / "users"
        auth.write_text(f"{USER}:{PASSWORD}\n")
        from helisitl.run.plan import run_metadata
        from helisitl.run.scenario import load

        sc = load(SCENARIO)
        meta = run_metadata(sc, SCENARIO, seed=sc.seed, duration=DURATION, speed=None,
                            controller=sc.controller_name, lockstep_line="auto")  # fmt: skip
        self.seed = sc.seed
        listen = [
            a for e in ("127.0.0.1", star.router_world, star.router_pilot) for a in ("--listen", f"tcp/{e}:{PORT}")
        ]
        self.router = star.start(star.middle, "router", "helisitl.run.cli", "router", *listen,
                                 "--bus-auth-dictionary", str(auth))  # fmt: skip
        _wait_for(lambda: "listening on" in star.output("router"), "the router", 60, [self.router])
        local = star.client("127.0.0.1")
        self.recorder = star.start(star.middle, "recorder", "helisitl.logs.logcli", "record", *local, "--out",
                                   str(self.log), "--meta-json", json.dumps(meta),
                                   "--stop-when-gone", "launcher")  # fmt: skip
        self.ground = star.start(star.middle, "ground", "tests.test_crosshost", "bring-up", *local)
        self.autopilot = star.start(star.pilot, "autopilot", "autopilot.process", "--scenario", SCENARIO,
                                    *star.client(star.router_pilot, pilot_port), *autopilot_args)  # fmt: skip
        _wait_for(lambda: "ready" in star.output("ground"), "the vehicle's bring-up", 240,
                  [self.router, self.recorder, self.ground, self.autopilot])  # fmt: skip

    def fly(self, *args: str) -> subprocess.Popen:
        s = self.star
        return s.start(s.world, "sim", "simulator.process", "--scenario", SCENARIO, "--duration", str(DURATION),
                       "--seed", str(self.seed), *s.client(s.router_world), *args)  # fmt: skip

    def clock_past(self, t_s: float) -> bool:
        lines = [ln for ln in self.star.output("ground").splitlines() if ln.startswith("clock ")]
        return bool(lines) and float(lines[-1].split()[1]) >= t_s

    def finish(self, sim: subprocess.Popen, timeout: float = 240) -> int:
        """The simulator's exit status; then the others stopped as ``heli-sitl run`` stops them (the autopilot,
        then the ground station, whose leaving finishes the recorder's file)."""
        code = sim.wait(timeout)
        for proc in (self.autopilot, self.ground):
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
                proc.wait(30)
        self.recorder.wait(60)
        self.router.send_signal(signal.SIGTERM)
        assert self.router.wait(30) == 0, self.star.output("router")
        return code


def _log_lines(log: Path, topic: str) -> list[str]:
    from helisitl.logs.recorder import read_log

    # in the file's order: read by log time, two lines of one instant came back as one
    return [str(entry.get("message")) for _, _, entry in read_log(log, topics=[topic], order="file")]


def _info(log: Path) -> str:
    done = subprocess.run([sys.executable, "-m", "helisitl.logs.logcli", "info", str(log)], capture_output=True,
                          text=True, timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_the_world_and_the_autopilot_cannot_reach_each_other_but_through_the_router(star):
    probe = "import socket,sys; s=socket.socket(); s.settimeout(2); sys.exit(s.connect_ex((sys.argv[1], 9)))"
    done = subprocess.run(["ip", "netns", "exec", star.world, sys.executable, "-c", probe, f"{PILOT_NET}.1"],
                          capture_output=True, text=True, timeout=30)  # fmt: skip
    assert done.returncode not in (0, 111), "the world reached the autopilot's host directly"  # 111: refused = reached


def test_a_flight_across_three_hosts_equals_the_loopback_run_bit_for_bit(star, loopback_metrics):
    flight = Flight(star)
    sim = flight.fly()
    assert flight.finish(sim) == 0, star.output("sim")
    assert "zenoh line" in star.output("sim"), star.output("sim")  # another host: never the local socket
    assert flight.recorder.returncode == 0, star.output("recorder")  # nothing lost
    info = _info(flight.log)
    assert "/raw/1/220/HELI_SIM_TRUTH" in info and "/raw/1/1/HELI_CTRL_POS" in info, info
    assert _metrics(flight.log) == loopback_metrics


def test_the_autopilots_link_down_for_2_s_holds_simulated_time_and_changes_no_metric(star, loopback_metrics):
    flight = Flight(star)
    # paced at half real time (a lockstep run's metrics do not depend on it): the ground station's clock lines
    # lag on a loaded machine, and at full speed the 3 s flight once ended before the link went down (CI)
    sim = flight.fly("--speed", "0.5")
    _wait_for(lambda: flight.clock_past(1.0), "simulated time 1 s", 120, [sim])
    star.link(False)
    assert sim.poll() is None, "the flight ended before the link went down"
    time.sleep(2.0)
    star.link(True)
    assert flight.finish(sim) == 0, star.output("sim")
    out = star.output("sim")
    waits = [ln for ln in out.splitlines() if "waiting at t = " in ln]
    backs = [ln for ln in out.splitlines() if "answered again" in ln]
    assert waits and backs, out
    stood = waits[0].split("waiting at t = ")[1].split(" s")[0]
    assert f"resuming at t = {stood} s" in backs[-1], out  # simulated time stood still meanwhile
    assert f"zenoh line to the autopilot 1/1 via tcp/{star.router_world}:{PORT}" in waits[0], out
    assert flight.recorder.returncode == 0, star.output("recorder")  # no frame lost
    said = _log_lines(flight.log, "/log/sim")
    assert any("waiting at t = " in m for m in said) and any("answered again" in m for m in said), said
    assert _metrics(flight.log) == loopback_metrics  # no control frame lost or repeated


def test_the_autopilots_link_down_too_long_ends_both_sides_naming_the_link(star):
    flight = Flight(star, ("--link-timeout", str(LINK_TIMEOUT_S)))
    sim = flight.fly()
    _wait_for(lambda: flight.clock_past(1.0), "simulated time 1 s", 120, [sim])
    star.link(False)
    try:
        code = sim.wait(60)
        flight.autopilot.wait(60)
    finally:
        star.link(True)
    assert code == EXIT_TIMEOUT, star.output("sim")
    assert f"zenoh line to the autopilot 1/1 via tcp/{star.router_world}:{PORT}: the link is down" in star.output("sim")
    assert flight.autopilot.returncode == EXIT_TIMEOUT, star.output("autopilot")
    assert f"from the simulator 1/{SIM_COMPID} (zenoh, via tcp/{star.router_pilot}:{PORT})" in star.output("autopilot")
    flight.finish(sim)
    info = _info(flight.log)  # the log complete up to the loss: readable, with the simulator's report
    assert "complete" in info and "/raw/1/220/HELI_SIM_TRUTH" in info, info
    said = _log_lines(flight.log, "/log/sim")
    assert any("waiting at t = " in m for m in said) and any("the link is down" in m for m in said), said
    # (the recorder counts the autopilot's frames that went into the dead link as lost: its exit status says so)


def _netem(star: Star) -> bool:
    """5 ms each way on the autopilot's link by netem; False where the kernel has no netem qdisc."""
    if shutil.which("tc") is None:
        return False
    for ns, dev in ((star.pilot, star.pilot_dev), (star.middle, star.pilot_peer)):
        done = subprocess.run(["tc", "-n", ns, "qdisc", "add", "dev", dev, "root", "netem", "delay", "5ms"],
                              capture_output=True, text=True, timeout=30)  # fmt: skip
        if done.returncode != 0:
            return False
    return True


def test_5_ms_each_way_slows_the_flight_and_changes_no_metric(star, loopback_metrics):
    pilot_port = PORT
    if not _netem(star):  # this machine's kernel: no netem (sch_netem); the same delay from a relay on the link
        pilot_port = PORT + 1
        star.start(star.middle, "delay", "tests.test_crosshost", "delay", f"{star.router_pilot}:{pilot_port}",
                   f"127.0.0.1:{PORT}", "0.005")  # fmt: skip
        _wait_for(lambda: "relaying" in star.output("delay"), "the delaying relay", 60)
    flight = Flight(star, pilot_port=pilot_port)
    sim = flight.fly()
    assert flight.finish(sim) == 0, star.output("sim")
    summary = star.output("sim").rsplit("heli-sim: ", 1)[1]
    wait_us = float(summary.split(" wait_us_per_frame")[0].rsplit(", ", 1)[1])
    assert wait_us >= 10_000, summary  # a round trip of at least 2 x 5 ms per frame
    assert _metrics(flight.log) == loopback_metrics


# -- the ground station of the middle namespace (run as a script) -----------------------------------------


def bring_up(argv: list[str]) -> int:
    """``bring-up --run-id ID [bus options]``: as ``heli-sitl run``'s launcher (its bus name, so the recorder
    finishes when it leaves), a client of the router: the autopilot's HEARTBEAT, the scenario loaded, armed,
    mode trajectory; 'ready', then 'clock T' per simulated tenth of a second, until SIGINT."""
    import argparse

    from gcs import Vehicle
    from gcs.transport import BusTransport, SimulatorClock
    from helisitl.run.bringup import heard_heartbeat, load_scenario
    from helisitl.run.launcher import HUB_NAME, LAUNCHER_COMPID, LAUNCHER_SYSID
    from helisitl.run.scenario import load
    from helisitl.transport import bus as busmod

    ap = argparse.ArgumentParser()
    busmod.add_bus_arguments(ap)
    a = ap.parse_args(argv)
    sc = load(SCENARIO)
    with busmod.Bus(a.run_id, LAUNCHER_SYSID, LAUNCHER_COMPID, HUB_NAME, busmod.config_from_args(a)) as bus:
        with Vehicle(BusTransport(bus)) as vehicle:
            deadline = time.monotonic() + 200
            while not heard_heartbeat(vehicle):
                if time.monotonic() > deadline:
                    print("no HEARTBEAT from the autopilot", flush=True)
                    return EXIT_TIMEOUT
            load_scenario(vehicle, sc)
            vehicle.action.arm()
            vehicle.action.set_mode("trajectory")
        print("ready", flush=True)
        clock, last = SimulatorClock(bus), -1.0
        try:
            while True:
                for msg in clock.drain():
                    if msg.time_unix_usec * 1e-6 >= last + 0.1:
                        last = msg.time_unix_usec * 1e-6
                        print(f"clock {last:.3f}", flush=True)
                time.sleep(0.02)
        except KeyboardInterrupt:
            return 0
        finally:
            clock.close()


def delay(listen: str, target: str, delay_s: float) -> None:
    """``delay HOST:PORT HOST:PORT SECONDS``: a TCP relay from ``listen`` to ``target`` that holds every byte
    ``delay_s`` in each direction, in order (netem's delay, where the kernel has no netem)."""
    import queue
    import socket
    import threading

    def pipe(src, dst):
        held = queue.Queue()

        def send():
            while (item := held.get()) is not None:
                time.sleep(max(0.0, item[0] - time.monotonic()))
                dst.sendall(item[1])
            dst.shutdown(socket.SHUT_WR)

        threading.Thread(target=send, daemon=True).start()
        while data := src.recv(65536):
            held.put((time.monotonic() + delay_s, data))
        held.put(None)

    host, port = listen.rsplit(":", 1)
    server = socket.create_server((host, int(port)))
    print("relaying", flush=True)
    while True:
        conn, _ = server.accept()
        up = socket.create_connection(tuple(target.rsplit(":", 1)))
        for s in (conn, up):
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        threading.Thread(target=pipe, args=(conn, up), daemon=True).start()
        threading.Thread(target=pipe, args=(up, conn), daemon=True).start()


if __name__ == "__main__":
    if sys.argv[1:2] == ["bring-up"]:
        sys.exit(bring_up(sys.argv[2:]))
    if sys.argv[1:2] == ["delay"] and len(sys.argv) == 5:
        sys.exit(delay(sys.argv[2], sys.argv[3], float(sys.argv[4])))
    sys.exit("usage: python -m tests.test_crosshost bring-up --run-id ID [bus options]")
