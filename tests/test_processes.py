"""Simulator, autopilot and recorder as separate OS processes (the process issue)."""

import re

import pytest

from autopilot.laws import registry
from gcs import Vehicle
from gcs.transport import BusTransport
from helisitl.analysis import metrics
from helisitl.logs.logseries import series_from_log
from helisitl.protocol.constants import MAV_STATE_CRITICAL
from helisitl.run import inprocess, launcher, scenario

pytestmark = pytest.mark.slow


@pytest.mark.timeout(300)
def test_launcher_lockstep_run_matches_in_process_and_loses_no_step(tmp_path):
    sc = scenario.load("paper")
    log = tmp_path / "run.mcap"
    m, path, _ = launcher.run(sc, "paper", duration=20.0, seed=1, speed=None, log_path=str(log), udp=None,
                              quiet=True)  # fmt: skip
    series = series_from_log(path, sc.gains.thrust_fullscale, sc.gains.torque_fullscale, sc.dt)
    assert len(series["t"]) == 20.0 * sc.control_rate_hz  # every frame logged: state, command, internals, truth
    ref = inprocess.run(sc, duration=20.0, seed=1)
    assert (series["positions"] == ref.meas[:, 0:3]).all()  # the same trajectory, bit for bit
    assert m == metrics.compute(inprocess.series_from_runlog(ref))


@pytest.mark.timeout(180)
@pytest.mark.parametrize("name", [n for n in registry.NAMES if n != "proposed"])  # proposed: the test above
def test_every_controller_flies_the_same_in_separate_processes(tmp_path, name):
    sc = scenario.load("paper").with_controller(name)
    m, path, _ = launcher.run(sc, "paper", duration=3.0, seed=1, speed=None, log_path=str(tmp_path / "run.mcap"),
                              udp=None, quiet=True, controller=name)  # fmt: skip
    series = series_from_log(path, sc.gains.thrust_fullscale, sc.gains.torque_fullscale, sc.dt)
    ref = inprocess.run(sc, duration=3.0, seed=1)
    assert len(series["t"]) == 3.0 * sc.control_rate_hz  # every frame
    assert (series["positions"] == ref.meas[:, 0:3]).all()  # the autopilot flew the named controller
    assert m == metrics.compute(inprocess.series_from_runlog(ref))


@pytest.mark.timeout(120)
def test_real_time_mode_keeps_pace(sitl):
    with sitl.bus():
        sitl.start("autopilot.process", "--scenario", "hover", "--scenario-trajectory", capture=True)
        sim = sitl.start("simulator.process", "--scenario", "hover", "--duration", "4", "--speed", "1", capture=True)
        out, err = sim.communicate(timeout=90)
    assert sim.returncode == 0, err
    counters = dict((k, float(v)) for v, k in re.findall(r"([\d.]+) (\w+)", out))
    # paced by the wall clock, not free-running: a broken pacer finishes in well under 4 s
    assert counters["wall_s"] >= 3.95 and counters["rtf"] <= 1.01, counters
    # lockstep: every frame flew its own command, however loaded the machine (it only runs slower; a
    # state whose answer is slow is re-sent after 20 ms and answered again, never held)
    assert counters["steps"] == 4000 and counters["held"] == 0, counters


@pytest.mark.timeout(120)
def test_killing_the_autopilot_stops_the_lockstep_simulator_with_a_clear_message(sitl):
    with sitl.bus() as bus:
        clock = bus.subscribe("SYSTEM_TIME")
        ap = sitl.start("autopilot.process", "--scenario", "hover", "--scenario-trajectory", capture=True)
        sim = sitl.start("simulator.process", "--scenario", "hover", "--duration", "600", "--resend", "0.2",
                         "--max-silent", "5", capture=True)  # fmt: skip
        while (msg := clock.recv(timeout=60)) is not None and msg.time_unix_usec < 1_000_000:
            pass
        assert msg is not None, "the simulator never reached t = 1 s"
        ap.kill()
        out, err = sim.communicate(timeout=60)
    assert sim.returncode == 3
    assert "no actuator command" in err and sitl.run_id in err


@pytest.mark.timeout(120)
def test_state_loss_failsafe_engages_and_clears(sitl):
    texts = []
    with sitl.bus() as bus:
        status = bus.subscribe("STATUSTEXT")
        beats = bus.subscribe("1/1/mav/HEARTBEAT")
        sitl.start("autopilot.process", "--scenario", "hover", "--scenario-trajectory", "--state-gap", "0.1",
                   capture=True)  # fmt: skip
        with Vehicle(BusTransport(bus)) as vehicle:
            vehicle.wait_heartbeat(60)
            vehicle.action.arm()
            vehicle.action.set_mode("trajectory")
        # paced at half real time: the withheld states' frames are not waited for, so at full speed the 0.6 s
        # window passes in ~15 wall ms, and under load the clock's ticks (the main session) came after the state
        # that ended it (the local line): the gap was then said whole at its end, "for 0.60 s" (CI)
        sim = sitl.start("simulator.process", "--scenario", "hover", "--duration", "3", "--drop-state", "1.0:1.6",
                         "--speed", "0.5", capture=True)  # fmt: skip
        out, err = sim.communicate(timeout=90)
        while (msg := status.recv(timeout=2.0)) is not None:
            texts.append(msg.text)
        critical = [b for b in beats.drain() if b.system_status == MAV_STATE_CRITICAL]
    assert sim.returncode == 0, err  # the failsafe's held commands kept the lockstep going
    failsafe = [t for t in texts if t.startswith("FAILSAFE no state")]
    assert failsafe, texts
    assert float(re.search(r"for ([\d.]+) s", failsafe[0]).group(1)) <= 0.15
    assert any(t.startswith("state restored at t=1.6") for t in texts), texts
    assert critical, "HEARTBEAT reports MAV_STATE_CRITICAL while the failsafe is on"
