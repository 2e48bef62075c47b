"""Real time is lockstep paced by the wall clock: a busy machine slows simulated time
down instead of holding commands, a ground station talking throughout changes nothing, and a
value that does not fit the wire never kills a process."""

import contextlib
import math
import re
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from gcs import Vehicle
from gcs.transport import BusTransport
from helisitl.analysis import metrics
from helisitl.core.wire_state import state_to_odometry
from helisitl.logs.recorder import read_log
from helisitl.protocol import codec, dialect
from helisitl.protocol.constants import AUTOPILOT_COMPID, MAV_STATE_CRITICAL, SIM_COMPID, TRAJECTORY
from helisitl.protocol.frames import FrameDecoder, FrameEncoder
from helisitl.run import launcher, scenario
from helisitl.transport import bus as busmod
from simulator.process import CATCH_UP_S, RTF_WINDOW_S

mod = dialect.load()
# the live factor is measured over RTF_WINDOW_S; a pacer that fell behind may make up CATCH_UP_S of it
RTF_CAP = 1.0 + CATCH_UP_S / RTF_WINDOW_S


@contextlib.contextmanager
def burning_every_core():
    """One CPU-bound process per core, for the duration of the block."""
    import os

    burners = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(os.cpu_count() or 2)]
    try:
        yield
    finally:
        for p in burners:
            p.kill()
            p.wait()


def _assert_every_bound_held(m):
    assert not m["lost"]
    for axis in metrics.AXES:
        assert m[axis]["violation_time_s"] == 0.0, (axis, m[axis])
        assert m[axis]["min_margin"] > 0.0, (axis, m[axis])


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_real_time_hover_on_a_machine_with_every_core_busy_holds_every_bound_and_holds_no_command(tmp_path):
    sc = scenario.load("hover")
    with burning_every_core():
        m, _log, pace = launcher.run(sc, "hover", duration=60.0, seed=1, speed=1.0, log_path=str(tmp_path / "rt.mcap"),
                                     udp=None, quiet=True)  # fmt: skip
    _assert_every_bound_held(m)
    assert m["duration_s"] == pytest.approx(60.0)
    assert pace["held"] == 0  # lockstep: every frame flew its own command
    assert pace["rtf"] is not None and 0.0 < pace["rtf"] <= RTF_CAP, pace  # capped at 1 (plus the catch-up)


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_real_time_hover_with_a_ground_station_updating_boundaries_and_trajectory_throughout(tmp_path, udp_port):
    sc = scenario.load("hover")
    port = udp_port
    done, updates, errors = threading.Event(), [], []

    def ground_station():
        try:
            # a GCS heartbeat every wall second (the bridge learns our address from it once it is up;
            # it also arms the ground-station-lost failsafe, which must not fire either)
            with Vehicle.connect(f"udpout:127.0.0.1:{port}", wall_factor=20.0, gcs_heartbeat=True) as v:
                v.wait_heartbeat(120)
                i = 0
                while not done.is_set():
                    i += 1
                    v.boundaries.set("X", lower=f"-{40 + i % 5}", upper=f"{40 + i % 3}")
                    v.trajectory.set("Z", f"-{10 + 0.5 * (i % 2)}")
                    updates.append(i)
                    time.sleep(0.5)
        except Exception as exc:  # noqa: BLE001 - reported by the test below
            if not done.is_set():
                errors.append(exc)

    with burning_every_core():
        gcs = threading.Thread(target=ground_station, daemon=True)
        gcs.start()
        try:
            m, log, pace = launcher.run(sc, "hover", duration=60.0, seed=1, speed=1.0,
                                        log_path=str(tmp_path / "gcs.mcap"), udp=f"udpin:127.0.0.1:{port}",
                                        quiet=True)  # fmt: skip
        finally:
            done.set()
            gcs.join(30)
    assert not errors, errors
    assert len(updates) >= 20, "the ground station kept talking during the run"
    texts = [d["text"] for _t, _l, d in read_log(log, topics=(f"/mav/1/{AUTOPILOT_COMPID}/STATUSTEXT",))]
    assert not [t for t in texts if "FAILSAFE" in t], texts
    _assert_every_bound_held(m)
    assert pace["held"] == 0
    assert pace["rtf"] is not None and 0.0 < pace["rtf"] <= RTF_CAP, pace


def test_a_float_beyond_float32_goes_out_as_infinity_and_is_reported_once():
    reports = []
    enc = FrameEncoder(1, 1, on_fitted=lambda name, fields: reports.append((name, fields)))
    for value in (1e39, -1e39, float("nan")):
        vec = [value, 0.5, 1.0]
        frame = enc.pack(mod.MAVLink_heli_ctrl_pos_message(7, *[vec] * 14, value))
        msg = FrameDecoder().decode(frame)
        assert msg.time_usec == 7 and msg.pos_d[1:] == [0.5, 1.0]
        if math.isnan(value):
            assert math.isnan(msg.thrust)
        else:
            assert msg.thrust == math.copysign(math.inf, value)
    assert len(reports) == 1 and reports[0][0] == "HELI_CTRL_POS" and "thrust" in reports[0][1]
    # integers out of range are clamped, not raised
    frame = enc.pack(mod.MAVLink_global_position_int_message(1, 1 << 40, 0, 0, 0, 10**6, 0, 0, 0))
    msg = FrameDecoder().decode(frame)
    assert msg.lat == 2**31 - 1 and msg.vx == 2**15 - 1


@pytest.mark.parametrize("bad", [1e39, float("nan")])
@pytest.mark.timeout(120)
def test_a_non_finite_controller_output_reaches_the_wire_and_sends_the_autopilot_to_its_failsafe(
    monkeypatch, bad, sitl
):
    import autopilot.plugins as step_mod  # the shipped law's step is called from there
    import autopilot.process as ap_mod
    from autopilot.laws.controller import O_THRUST

    real_step = step_mod.builtin_step
    frames = {"n": 0}

    def faulty_step(meas, refs, gain_values, state, dt, first, cmd, out, work):
        real_step(meas, refs, gain_values, state, dt, first, cmd, out, work)
        frames["n"] += 1
        if 3 <= frames["n"] <= 5:  # three frames of a broken controller, then it recovers
            cmd[0] = bad
            out[O_THRUST] = bad

    monkeypatch.setattr(step_mod, "builtin_step", faulty_step)
    sc = scenario.load("hover")
    with sitl.bus(1, AUTOPILOT_COMPID, "autopilot") as bus, \
            busmod.Bus(sitl.run_id, 1, SIM_COMPID, "sim", busmod.BusConfig.member(sitl.port)) as sim:  # fmt: skip
        assert sim.wait_for_peer("autopilot", timeout=10) is not None
        answers = sim.subscribe(f"1/{AUTOPILOT_COMPID}/mav/HIL_ACTUATOR_CONTROLS")
        internals = sim.subscribe(f"1/{AUTOPILOT_COMPID}/mav/HELI_CTRL_POS")
        texts = sim.subscribe(f"1/{AUTOPILOT_COMPID}/mav/STATUSTEXT")
        beats = sim.subscribe(f"1/{AUTOPILOT_COMPID}/mav/HEARTBEAT")
        pilot = ap_mod.Autopilot(sc, bus)
        pilot.armed, pilot.mode = True, TRAJECTORY
        frames["n"] = 0  # the warm-up step does not count: frames 3-5 are the states k = 2, 3, 4
        for name in ("HIL_ACTUATOR_CONTROLS", "HELI_CTRL_POS", "STATUSTEXT"):
            assert bus.wait_for_subscriber(name, timeout=10)
        fields = np.empty(13)
        state_to_odometry(sc.x0, fields)
        for k in range(8):
            state = codec.odometry(k * sc.control_dt_us, fields)
            pilot.on_state(FrameDecoder().decode(FrameEncoder(1, SIM_COMPID).pack(state)))  # never raises
        pilot.flush_batches()  # the log's copies go out in ~20 ms batches: the last ones now
        got = [answers.recv(timeout=5) for _ in range(8)]
        ctrl = [internals.recv(timeout=5) for _ in range(8)]
        collected = []
        while (t := texts.recv(timeout=1.0)) is not None:
            collected.append(t.text)
        critical = [b for b in beats.drain() if b.system_status == MAV_STATE_CRITICAL]
    assert [a.time_usec for a in got] == [k * sc.control_dt_us for k in range(8)]  # every state answered
    controls = np.array([a.controls[:4] for a in got])
    assert np.isfinite(controls).all()  # the simulator is never sent the broken value
    assert (controls[2:5] == controls[1]).all()  # the last good command is held during the fault
    thrusts = [c.thrust for c in ctrl]
    assert all(math.isinf(v) for v in thrusts[2:5]) if bad == 1e39 else all(math.isnan(v) for v in thrusts[2:5])
    assert math.isfinite(thrusts[5])  # the controller restarted from the measured state
    assert any(t.startswith("FAILSAFE controller output not finite") for t in collected), collected
    assert sum(t.startswith("FAILSAFE controller") for t in collected) == 1, "reported once per episode"
    assert any(t.startswith("controller output finite again") for t in collected), collected
    assert critical, "HEARTBEAT reports MAV_STATE_CRITICAL during the fault"


@pytest.mark.timeout(120)
def test_a_re_sent_state_is_answered_again_and_an_older_one_is_never_flown(sitl):
    import autopilot.process as ap_mod

    sc = scenario.load("hover")
    with sitl.bus(1, AUTOPILOT_COMPID, "autopilot") as bus, \
            busmod.Bus(sitl.run_id, 1, SIM_COMPID, "sim", busmod.BusConfig.member(sitl.port)) as sim:  # fmt: skip
        assert sim.wait_for_peer("autopilot", timeout=10) is not None
        answers = sim.subscribe_values("HIL_ACTUATOR_CONTROLS", lockstep=True, source=f"1/{AUTOPILOT_COMPID}")
        logged = sim.subscribe(f"1/{AUTOPILOT_COMPID}/mav/HIL_ACTUATOR_CONTROLS")
        assert bus.open_line_to_peer(30)  # the sim's line is announced: the autopilot's connects to it
        pilot = ap_mod.Autopilot(sc, bus)
        pilot.armed, pilot.mode = True, TRAJECTORY
        fields = np.empty(13)
        state_to_odometry(sc.x0, fields)
        dt = sc.control_dt_us
        deadline = time.monotonic() + 30
        pilot.on_state_values(0, fields)
        while answers.wait(0.2) is None and time.monotonic() < deadline:
            pilot.on_state_values(0, fields)  # re-sent until the line links (answered again, stepped once)
        for k in (1, 2):
            pilot.on_state_values(k * dt, fields)
        while answers.wait(0.5) is not None:
            pass
        steps = pilot.steps
        for k in (3, 3, 1, 4):  # a re-sent state, then a delayed duplicate of an older one
            pilot.on_state_values(k * dt, fields)
        stamps = []
        while (a := answers.wait(2.0)) is not None:
            stamps.append(a[0])
        pilot.flush_batches()
        log = []
        while (m := logged.recv(timeout=2.0)) is not None:
            log.append(m.time_usec)
    assert stamps == [3 * dt, 3 * dt, 4 * dt]  # answered again, the older one not at all
    assert pilot.steps == steps + 2 and pilot.stale_states == 1  # each state stepped once, in order
    assert log == [k * dt for k in range(5)]  # the log has each answer once


@pytest.mark.timeout(180)
def test_holding_late_commands_is_fault_injection_counted_per_frame_and_the_pacing_is_on_the_wire(sitl):
    with sitl.bus() as bus:
        named = bus.subscribe(f"1/{SIM_COMPID}/mav/NAMED_VALUE_FLOAT")
        held = bus.subscribe(f"1/{SIM_COMPID}/mav/NAMED_VALUE_INT")
        sitl.start("autopilot.process", "--scenario", "hover", "--scenario-trajectory")
        with Vehicle(BusTransport(bus)) as vehicle:
            vehicle.wait_heartbeat(60)
            vehicle.action.arm()
            vehicle.action.set_mode("trajectory")
        # a 20 us deadline: no Python round trip makes it, so (nearly) every frame holds the last command
        sim = subprocess.run([sys.executable, "-m", "simulator.process", "--run-id", sitl.run_id, *sitl.member,
                              "--scenario", "hover", "--duration", "2", "--deadline", "0.02"], capture_output=True,
                             text=True, timeout=120)  # fmt: skip
        values = {}
        while (msg := named.recv(timeout=2.0)) is not None:
            values.setdefault(msg.name, []).append(msg.value)
        counts = [m.value for m in held.drain() if m.name == "held"]  # (line_local goes out beside it)
    assert sim.returncode == 0, sim.stderr
    counters = dict((k, float(v)) for v, k in re.findall(r"([\d.]+) (\w+)", sim.stdout))
    frames = round(2.0 * scenario.load("hover").control_rate_hz)  # 2 s of control frames
    # most frames hold; a descheduled simulator can find a few answers already there when it looks
    assert counters["frames"] == frames and counters["held"] >= 0.5 * frames, counters
    assert counts and counts[-1] == counters["held"], "the held count goes out as NAMED_VALUE_INT held"
    assert values["rtf"] and values["rtf_run"] and all(v > 0 for v in values["rtf"]), values
