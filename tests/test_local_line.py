"""The local lockstep line (helisitl.transport.local_line): who may use it, what a peer's death or stop does,
the fault injector on it, and the choice between it and the zenoh line (--line), on one host and across two
(network namespaces)."""

import dataclasses
import os
import shutil
import socket
import subprocess
import sys
import time
import uuid

import numpy as np
import pytest

from helisitl.protocol import codec
from helisitl.protocol.constants import AUTOPILOT_COMPID, SIM_COMPID
from helisitl.testing import faults
from helisitl.transport import local_line
from helisitl.transport.bus import Bus, BusConfig, LineClosed, LocalLineUnavailable, free_tcp_port
from helisitl.transport.keys import local_line_from_key, local_line_key, lockstep_key

SIM, AP = f"1/{SIM_COMPID}", f"1/{AUTOPILOT_COMPID}"


# -- decisions and the socket itself ------------------------------------------------------------


def test_admission_refuses_another_user_and_a_second_peer():
    assert local_line.admission(1000, 1000, busy=False) is None
    assert "user 1001" in local_line.admission(1001, 1000, busy=False)
    assert "already has its peer" in local_line.admission(1000, 1000, busy=True)


def test_an_announcement_reads_back_as_its_host_and_path():
    key = local_line_key("run1", 1, 1, "abc123", "/tmp/heli-line-x/line")
    assert local_line_from_key(key) == ("abc123", "/tmp/heli-line-x/line")
    assert local_line_from_key("heli-lockstep/run1/endpoint/1/1/tcp~127.0.0.1:7447") is None


def test_the_socket_lies_in_a_directory_only_its_user_can_enter():
    with local_line.LocalListener("t") as listener:
        assert os.stat(listener.directory).st_mode & 0o777 == 0o700
        assert os.stat(listener.directory).st_uid == os.geteuid()
    assert not os.path.exists(listener.directory), "the directory outlived its line"


def test_the_directories_a_killed_process_left_are_swept_and_no_live_one(tmp_path):
    """A SIGKILLed autopilot leaves its line's directory behind; the next line made here removes it, and leaves
    a live process's, one whose socket is still bound (a process in another pid namespace) and an older name."""
    dead = int(subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                              text=True, check=True).stdout)  # fmt: skip
    left = {name: tmp_path / name for name in (f"heli-line-x-p{dead}-a1", f"heli-line-x-p{os.getpid()}-b2",
                                               f"heli-line-y-p{dead}-c3", "heli-line-x-d4")}  # fmt: skip
    for path in left.values():
        path.mkdir(mode=0o700)
        (path / "line").write_bytes(b"")
    held = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    (left[f"heli-line-y-p{dead}-c3"] / "line").unlink()
    held.bind(str(left[f"heli-line-y-p{dead}-c3"] / "line"))  # bound: someone we cannot see holds it
    held.listen(1)
    try:
        assert local_line.sweep_stale_lines(str(tmp_path)) == 1
        assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
            [f"heli-line-x-p{os.getpid()}-b2", f"heli-line-y-p{dead}-c3", "heli-line-x-d4"])  # fmt: skip
    finally:
        held.close()
    made = local_line.line_directory("x")  # (it sweeps its own base first, the same way)
    try:
        assert f"-p{os.getpid()}-" in os.path.basename(made)
    finally:
        os.rmdir(made)


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to start a process of another user")
def test_a_process_of_another_user_cannot_reach_the_socket():
    with local_line.LocalListener("t") as listener:
        pid = os.fork()
        if pid == 0:  # the child: another user, trying the socket (nothing but system calls after the fork)
            code = 1
            try:
                os.setuid(65534)
                socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET).connect(listener.path)
            except PermissionError:
                code = 13
            except BaseException:  # noqa: BLE001 - the child must exit whatever happens
                code = 2
            os._exit(code)
        _, status = os.waitpid(pid, 0)
        assert os.waitstatus_to_exitcode(status) == 13, "another user's process reached the socket"
        assert listener.accept() is None


def test_a_second_connection_is_refused_and_counted_and_the_peer_keeps_the_line():
    with local_line.LocalListener("t") as listener:
        peer = local_line.connect(listener.path)
        server = local_line.LocalServer(listener)
        assert server.current() is not None
        intruder = local_line.connect(listener.path)  # queued by the kernel until the listener looks
        server.refuse_waiting()
        assert listener.refused == 1 and "already has its peer" in listener.last_refusal
        with pytest.raises(LineClosed):
            intruder.recv(1.0)  # closed by the listener
        assert peer.send(b"x") and server.conn.recv(1.0) == b"x"


def test_a_receive_waits_its_timeout_and_a_send_to_a_full_buffer_does_not_block():
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    ca, cb = local_line.LocalConnection(a), local_line.LocalConnection(b)
    t0 = time.monotonic()
    assert ca.recv(0.05) is None and 0.04 <= time.monotonic() - t0 < 1.0
    assert ca.recv(0.0) is None
    t0 = time.monotonic()
    sent = sum(ca.send(bytes(200)) for _ in range(100_000))  # nobody reads b
    assert time.monotonic() - t0 < 5.0 and sent < 100_000 and ca.send_dropped == 100_000 - sent
    cb.close()
    ca.send(b"x")
    with pytest.raises(LineClosed):
        for _ in range(3):
            ca.recv(0.1)


# -- the line between two buses ----------------------------------------------------------------


@pytest.fixture
def pair():
    """An autopilot's bus (serving its local line) and a simulator's on one run."""
    rid, port = f"ll-{uuid.uuid4().hex[:8]}", free_tcp_port()
    with Bus(rid, 1, AUTOPILOT_COMPID, "autopilot", BusConfig.hub(port)) as ap, \
            Bus(rid, 1, SIM_COMPID, "sim", BusConfig.member(port)) as sim:  # fmt: skip
        assert sim.wait_for_peer("autopilot", timeout=10) is not None
        yield ap, sim


def _state(sim, t_us: int) -> bytes:
    return sim.packer("ODOMETRY")(codec.odometry_values(t_us, np.zeros(13)))


def _answer(ap, t_us: int) -> bytes:
    return ap.packer("HIL_ACTUATOR_CONTROLS")(codec.actuator_controls_values(t_us, np.zeros(16), True))


def _open(ap, sim):
    states = ap.subscribe_values("ODOMETRY", lockstep=True, source=SIM, serve_local=True)
    answer = ap.lockstep_publisher("HIL_ACTUATOR_CONTROLS")
    assert sim.connect_local_line(AP, timeout=5.0) and sim.line_used == "local"
    answers = sim.subscribe_values("HIL_ACTUATOR_CONTROLS", lockstep=True, source=AP)
    return states, answer, answers, sim.lockstep_publisher("ODOMETRY")


def test_the_exchange_goes_over_the_local_line_and_a_foreign_connection_is_refused_and_counted(pair):
    ap, sim = pair
    states, answer, answers, put = _open(ap, sim)
    intruder = None
    for k in range(local_line.REFUSE_EVERY + 50):  # the listener looks for intruders every REFUSE_EVERY frames
        t_us = k * 4000
        put(_state(sim, t_us))
        got = states.wait(2.0)
        assert got is not None and got[codec.ODOMETRY_STAMP] == t_us
        answer(_answer(ap, t_us))
        back = answers.wait(2.0)
        assert back is not None and back[codec.COMMAND_STAMP] == t_us
        if k == 10:
            intruder = local_line.connect(ap.local_server.listener.path)
    assert ap.local_server.refused == 1, "the foreign connection was not refused while the simulator was on"
    with pytest.raises(LineClosed):
        intruder.recv(1.0)


def test_a_frame_from_another_source_on_the_line_is_not_taken(pair):
    ap, sim = pair
    states, _answer_put, _answers, _put = _open(ap, sim)
    sim._local.conn.send(ap.packer("ODOMETRY")(codec.odometry_values(0, np.zeros(13))))  # the autopilot's ids
    assert states.wait(0.3) is None


def test_a_simulator_that_closes_its_end_frees_the_line_for_the_next(pair):
    ap, sim = pair
    states, _answer_put, _answers, put = _open(ap, sim)
    put(_state(sim, 0))
    assert states.wait(2.0) is not None
    sim._local.conn.close()
    assert states.wait(0.2) is None and ap.local_server.conn is None
    again = local_line.connect(ap.local_server.listener.path)
    assert states.wait(0.1) is None and ap.local_server.peers == 2 and again is not None


def test_an_autopilot_that_closes_its_end_is_a_clean_error_at_once(pair):
    ap, sim = pair
    _states, _answer_put, answers, _put = _open(ap, sim)
    ap.local_server.close()
    t0 = time.monotonic()
    with pytest.raises(LineClosed):
        answers.wait(5.0)
    assert time.monotonic() - t0 < 1.0


def test_line_zenoh_serves_no_local_line_and_line_local_without_one_is_refused():
    rid, port = f"ll-{uuid.uuid4().hex[:8]}", free_tcp_port()
    hub, member = BusConfig.hub(port), BusConfig.member(port)
    with Bus(rid, 1, AUTOPILOT_COMPID, "autopilot", dataclasses.replace(hub, line="zenoh")) as ap, \
            Bus(rid, 1, SIM_COMPID, "sim", dataclasses.replace(member, line="local")) as sim:  # fmt: skip
        ap.subscribe_values("ODOMETRY", lockstep=True, source=SIM, serve_local=True)
        assert ap.local_server is None
        with pytest.raises(LocalLineUnavailable, match="--line local"):
            sim.connect_local_line(AP, timeout=0.5)


def test_a_line_announced_for_another_host_is_not_used(pair, monkeypatch):
    ap, sim = pair
    ap.subscribe_values("ODOMETRY", lockstep=True, source=SIM, serve_local=True)
    monkeypatch.setattr("helisitl.transport.local_ends.host_identity", lambda: "elsewhere")
    assert not sim.connect_local_line(AP, timeout=0.5) and sim.line_used == "zenoh"


@pytest.mark.parametrize("spec, expect", [("drop=1", 0), ("dup=1", 2)])
def test_the_fault_injector_stands_in_front_of_the_local_line(pair, monkeypatch, spec, expect):
    ap, sim = pair
    monkeypatch.setenv(faults.ENV, f"{spec},seed=1,lines=lockstep,procs=sim")
    states, _answer_put, _answers, put = _open(ap, sim)
    put(_state(sim, 0))
    got = []
    while (values := states.wait(0.3)) is not None:
        got.append(values[codec.ODOMETRY_STAMP])
    assert got == [0] * expect


# -- real processes -----------------------------------------------------------------------------


def _start_pair(sitl, *sim_args, ap_args=()):
    ap = sitl.start("autopilot.process", "--scenario", "hover", "--scenario-trajectory", *ap_args, capture=True)
    sim = sitl.start("simulator.process", "--scenario", "hover", *sim_args, capture=True)
    return ap, sim


def _until(clock, t_us: int, timeout: float = 120.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        msg = clock.recv(timeout=5.0)
        if msg is not None and msg.time_unix_usec >= t_us:
            return msg
    raise AssertionError(f"the simulator never reached t = {t_us / 1e6} s")


@pytest.mark.timeout(180)
def test_an_autopilot_killed_mid_run_stops_the_simulator_at_once_not_after_its_silence(sitl):
    with sitl.bus() as bus:
        clock = bus.subscribe("SYSTEM_TIME")
        ap, sim = _start_pair(sitl, "--duration", "600", "--resend", "1", "--max-silent", "100")
        _until(clock, 1_000_000)
        ap.kill()
        t0 = time.monotonic()
        _out, err = sim.communicate(timeout=60)
    assert sim.returncode == 3, err
    assert "closed the local lockstep line" in err and sitl.run_id in err
    assert time.monotonic() - t0 < 30.0, "the simulator waited for the silence bound (100 s), not the line's close"


@pytest.mark.timeout(240)
def test_an_autopilot_stopped_for_10_s_blocks_nothing_and_the_run_goes_on_exactly_once_per_frame(sitl):
    duration = 2.0
    with sitl.bus() as bus:
        clock = bus.subscribe("SYSTEM_TIME")
        ap, sim = _start_pair(sitl, "--duration", str(duration), "--resend", "0.2", "--max-silent", "200")
        _until(clock, 500_000)
        with faults.paused(ap, 10.0):
            pass
        out, err = sim.communicate(timeout=180)
    assert sim.returncode == 0, err
    summary = out.split("heli-sim:", 1)[1].strip()
    counters = {k: v for v, k in (item.split(" ", 1) for item in summary.split(", "))}
    assert counters["line"] == "local"
    assert int(counters["steps"]) == round(duration * 1000) and int(counters["frames"]) == round(duration * 250)
    assert int(counters["resends"]) >= 10, counters  # re-sent through the stop, answered once it ended


@pytest.mark.timeout(180)
@pytest.mark.parametrize("line", ["zenoh", "local"])
def test_line_zenoh_and_line_local_each_fly_on_the_line_asked_for(sitl, line):
    with sitl.bus():  # the run's hub
        ap, sim = _start_pair(sitl, "--duration", "0.5", "--line", line)
        out, err = sim.communicate(timeout=150)
    assert sim.returncode == 0, err
    assert f"{line} line" in out and "500 steps" in out


@pytest.mark.slow
@pytest.mark.timeout(300)
@pytest.mark.parametrize("line", ["zenoh", "local"])
def test_a_signed_bus_flies_the_lockstep_on_either_line_as_the_unsigned_one(tmp_path, line):
    """--bus-signing signs the lockstep frames too (they went out unsigned and were refused by the peer's
    check: the run stopped at its first frame); a re-sent frame is signed anew, so the replay check takes it."""
    metrics = {}
    for signed in (False, True):
        out = tmp_path / f"{line}-{signed}.json"
        args = [
            sys.executable,
            "-m",
            "helisitl.run.cli",
            "run",
            "--scenario",
            "hover",
            "--duration",
            "1",
            "--line",
            line,
            "--log",
            str(tmp_path / f"{line}-{signed}.mcap"),
            "--metrics-json",
            str(out),
        ]
        done = subprocess.run(args + (["--bus-signing"] if signed else []), capture_output=True, text=True,
                              timeout=240)  # fmt: skip
        assert done.returncode == 0, done.stderr[-3000:]
        assert f"{line} lockstep line" in done.stdout + done.stderr
        metrics[signed] = out.read_bytes()
    assert metrics[True] == metrics[False]


@pytest.mark.timeout(180)
def test_line_local_against_an_autopilot_on_zenoh_only_is_a_clear_error(sitl):
    with sitl.bus():
        ap, sim = _start_pair(sitl, "--duration", "0.5", "--line", "local", ap_args=("--line", "zenoh"))
        _out, err = sim.communicate(timeout=150)
    assert sim.returncode == 3 and "--line local" in err


def test_while_the_local_line_is_in_use_the_zenoh_line_is_read_counted_and_never_stepped(pair):
    ap, sim = pair
    states, _answer_put, _answers, put = _open(ap, sim)
    # from the simulator's main session, as anyone on the bus could (the hostile-input tests do so from the hub)
    publisher = sim.session.declare_publisher(lockstep_key(sim.run_id, 1, SIM_COMPID, "ODOMETRY"))
    deadline = time.monotonic() + 10.0
    while not publisher.matching_status.matching and time.monotonic() < deadline:
        time.sleep(0.01)
    zenoh_put = publisher.put
    broken = bytearray(_state(sim, 999_000))
    broken[-1] ^= 0xFF  # its CRC
    deadline = time.monotonic() + 10.0
    while states.counters.bad_crc == 0 and time.monotonic() < deadline:
        zenoh_put(bytes(broken))
        zenoh_put(_state(sim, 888_000))
        put(_state(sim, 0))
        got = states.wait(1.0)
        assert got is not None and got[codec.ODOMETRY_STAMP] == 0, "a state from the zenoh line was stepped"
        states.wait(0.05)  # idle: the zenoh line is looked at
    assert states.counters.bad_crc >= 1 and states.ignored >= 1


# -- two hosts: network namespaces joined by a veth pair (root only) --------------------------------


@pytest.fixture
def two_hosts():
    """Two network namespaces (each another host for the line: its own mount and network namespace) joined by
    a veth pair: (name A, address A, name B)."""
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("needs root and ip(8) to make network namespaces")
    tag = uuid.uuid4().hex[:6]
    a, b = f"hla{tag}", f"hlb{tag}"
    octet = int(tag[:2], 16) % 250 + 1
    addr_a, addr_b = f"169.254.{octet}.1", f"169.254.{octet}.2"

    def ip(*args):
        subprocess.run(["ip", *args], check=True, capture_output=True, timeout=30)

    ip("netns", "add", a)
    ip("netns", "add", b)
    try:
        ip("link", "add", f"va{tag}", "type", "veth", "peer", "name", f"vb{tag}")
        ip("link", "set", f"va{tag}", "netns", a)
        ip("link", "set", f"vb{tag}", "netns", b)
        for ns, dev, addr in ((a, f"va{tag}", addr_a), (b, f"vb{tag}", addr_b)):
            ip("-n", ns, "addr", "add", f"{addr}/30", "dev", dev)
            ip("-n", ns, "link", "set", dev, "up")
            ip("-n", ns, "link", "set", "lo", "up")
        yield a, addr_a, b
    finally:
        subprocess.run(["ip", "netns", "del", a], capture_output=True, timeout=30)
        subprocess.run(["ip", "netns", "del", b], capture_output=True, timeout=30)


def _in_netns(ns: str, module: str, *args: str):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    return subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, "-m", module, *args], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip


@pytest.mark.slow
@pytest.mark.timeout(240)
@pytest.mark.parametrize("line, flies", [("auto", True), ("local", False)])
def test_across_two_hosts_auto_takes_the_zenoh_line_and_local_is_a_clear_error(two_hosts, line, flies):
    a, addr_a, b = two_hosts
    rid, port = f"two-{uuid.uuid4().hex[:8]}", 7447
    ap = _in_netns(a, "autopilot.process", "--run-id", rid, "--scenario", "hover", "--listen", f"tcp/{addr_a}:{port}",
                   "--bus-insecure")  # fmt: skip
    try:
        sim = _in_netns(b, "simulator.process", "--run-id", rid, "--scenario", "hover", "--duration", "0.5",
                        "--connect", f"tcp/{addr_a}:{port}", "--line", line)  # fmt: skip
        out, err = sim.communicate(timeout=200)
    finally:
        ap.terminate()
        ap.communicate(timeout=30)
    if flies:
        assert sim.returncode == 0, err
        assert "zenoh line" in out and "500 steps" in out
    else:
        assert sim.returncode == 3 and "--line local" in err and "another host" in err, err


@pytest.mark.timeout(180)
def test_a_simulator_killed_mid_run_leaves_the_autopilot_serving_its_line_for_the_next(sitl):
    with sitl.bus() as bus:
        clock = bus.subscribe("SYSTEM_TIME")
        ap, sim = _start_pair(sitl, "--duration", "600")
        _until(clock, 500_000)
        sim.kill()
        sim.wait(30)
        time.sleep(2.0)
        assert ap.poll() is None, "the autopilot died with its simulator"
        lines = bus._local.announced(1, AUTOPILOT_COMPID)
        assert len(lines) == 1, lines
        after = local_line.connect(lines[0][1])  # admitted: the line has no peer any more
        assert after.recv(0.5) is None, "the autopilot refused the next simulator"
        after.close()
