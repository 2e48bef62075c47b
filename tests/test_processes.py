"""Simulator, autopilot and recorder as separate OS processes (the process issue)."""

import re
import subprocess
import sys
import uuid

import pytest

from autopilot import registry
from helisitl import bus as busmod
from helisitl import inprocess, launcher, metrics, scenario
from helisitl.logseries import series_from_log


def _member(port):
    return busmod.BusConfig.member(port).to_args()


def _start(module, run_id, port, *args):
    return subprocess.Popen([sys.executable, "-m", module, "--run-id", run_id, *_member(port), *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip


def _run_id(tag):
    return f"{tag}-{uuid.uuid4().hex[:8]}"


@pytest.mark.timeout(300)
def test_launcher_lockstep_run_matches_in_process_and_loses_no_step(tmp_path):
    sc = scenario.load("paper")
    log = tmp_path / "run.mcap"
    m, path, _ = launcher.run(sc, "paper", duration=20.0, seed=1, speed=None, log_path=str(log), udp=None,
                              quiet=True)  # fmt: skip
    series = series_from_log(path, sc.gains.thrust_fullscale, sc.gains.torque_fullscale, sc.dt)
    assert len(series["t"]) == 20000  # every step logged: state, command, internals, truth
    ref = inprocess.run(sc, duration=20.0, seed=1)
    assert (series["positions"] == ref.meas[:, 0:3]).all()  # the same trajectory, bit for bit
    assert m == metrics.compute(metrics.series_from_runlog(ref))


@pytest.mark.timeout(180)
@pytest.mark.parametrize("name", [n for n in registry.NAMES if n != "proposed"])  # proposed: the test above
def test_every_controller_flies_the_same_in_separate_processes(tmp_path, name):
    sc = scenario.load("paper").with_controller(name)
    m, path, _ = launcher.run(sc, "paper", duration=3.0, seed=1, speed=None, log_path=str(tmp_path / "run.mcap"),
                              udp=None, quiet=True, controller=name)  # fmt: skip
    series = series_from_log(path, sc.gains.thrust_fullscale, sc.gains.torque_fullscale, sc.dt)
    ref = inprocess.run(sc, duration=3.0, seed=1)
    assert len(series["t"]) == 3000
    assert (series["positions"] == ref.meas[:, 0:3]).all()  # the autopilot flew the named controller
    assert m == metrics.compute(metrics.series_from_runlog(ref))


@pytest.mark.timeout(120)
def test_real_time_mode_keeps_pace():
    run_id, port = _run_id("rt"), busmod.free_tcp_port()
    with busmod.Bus(run_id, 250, 190, "test", busmod.BusConfig.hub(port)):
        ap = _start("autopilot.process", run_id, port, "--scenario", "hover", "--scenario-trajectory")
        sim = _start("simulator.process", run_id, port, "--scenario", "hover", "--duration", "4", "--speed", "1")
        try:
            out, err = sim.communicate(timeout=90)
        finally:
            ap.kill()
            ap.wait()
    assert sim.returncode == 0, err
    counters = dict((k, float(v)) for v, k in re.findall(r"([\d.]+) (\w+)", out))
    # paced, not free-running (a broken pacer finishes in well under 4 s) and not stalling; the
    # upper margin is wide because a loaded 2-core CI machine shares its cores with the test
    assert 3.95 <= counters["wall_s"] <= 6.0, counters
    # a 1 kHz answer within one 1 ms step is not guaranteed for Python processes sharing 2 cores;
    # a late answer is held for one step and counted, never lost
    assert counters["steps"] == 4000 and counters["late"] <= 0.5 * counters["steps"], counters


@pytest.mark.timeout(120)
def test_killing_the_autopilot_stops_the_lockstep_simulator_with_a_clear_message():
    run_id, port = _run_id("kill"), busmod.free_tcp_port()
    with busmod.Bus(run_id, 250, 190, "test", busmod.BusConfig.hub(port)) as bus:
        clock = bus.subscribe("SYSTEM_TIME")
        ap = _start("autopilot.process", run_id, port, "--scenario", "hover", "--scenario-trajectory")
        sim = _start("simulator.process", run_id, port, "--scenario", "hover", "--duration", "600",
                     "--resend", "0.2", "--max-silent", "5")  # fmt: skip
        try:
            while (msg := clock.recv(timeout=60)) is not None and msg.time_unix_usec < 1_000_000:
                pass
            assert msg is not None, "the simulator never reached t = 1 s"
            ap.kill()
            out, err = sim.communicate(timeout=60)
        finally:
            for p in (ap, sim):
                p.kill()
                p.wait()
    assert sim.returncode == 3
    assert "no actuator command" in err and run_id in err


@pytest.mark.timeout(120)
def test_state_loss_failsafe_engages_and_clears():
    run_id, port = _run_id("fs"), busmod.free_tcp_port()
    texts = []
    with busmod.Bus(run_id, 250, 190, "test", busmod.BusConfig.hub(port)) as bus:
        status = bus.subscribe("STATUSTEXT")
        beats = bus.subscribe("1/1/mav/HEARTBEAT")
        ap = _start("autopilot.process", run_id, port, "--scenario", "hover", "--scenario-trajectory",
                    "--state-gap", "0.1")  # fmt: skip
        from gcs.link import GcsLink

        link = GcsLink(bus)
        link.wait_heartbeat(60)
        link.arm()
        link.set_mode("trajectory")
        sim = _start("simulator.process", run_id, port, "--scenario", "hover", "--duration", "3",
                     "--drop-state", "1.0:1.6")  # fmt: skip
        try:
            out, err = sim.communicate(timeout=90)
            while (msg := status.recv(timeout=2.0)) is not None:
                texts.append(msg.text)
            critical = [b for b in beats.drain() if b.system_status == 5]
        finally:
            ap.kill()
            ap.wait()
    assert sim.returncode == 0, err  # the failsafe's held commands kept the lockstep going
    failsafe = [t for t in texts if t.startswith("FAILSAFE no state")]
    assert failsafe, texts
    assert float(re.search(r"for ([\d.]+) s", failsafe[0]).group(1)) <= 0.15
    assert any(t.startswith("state restored at t=1.6") for t in texts), texts
    assert critical, "HEARTBEAT reports MAV_STATE_CRITICAL while the failsafe is on"
