"""Real time is lockstep paced by the wall clock (issue 10): a busy machine slows simulated time
down instead of holding commands, a ground station talking throughout changes nothing, and a
value that does not fit the wire never kills a process."""

import contextlib
import math
import socket
import subprocess
import sys
import threading
import time
import uuid

import numpy as np
import pytest

from helisitl import bus as busmod
from helisitl import dialect, launcher, metrics, scenario
from helisitl.dialect.frames import FrameDecoder, FrameEncoder
from helisitl.recorder import read_log

mod = dialect.load()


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


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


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
    assert pace["rtf"] is not None and 0.0 < pace["rtf"] < 1.0, pace  # capped at 1, slower when starved


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_real_time_hover_with_a_ground_station_updating_boundaries_and_trajectory_throughout(tmp_path):
    from gcs import Vehicle

    sc = scenario.load("hover")
    port = _free_udp_port()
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
    texts = [d["text"] for _t, _l, d in read_log(log, topics=("/mav/1/1/STATUSTEXT",))]
    assert not [t for t in texts if "FAILSAFE" in t], texts
    _assert_every_bound_held(m)
    assert pace["held"] == 0
    assert pace["rtf"] is not None and 0.0 < pace["rtf"] < 1.0, pace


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
def test_a_non_finite_controller_output_reaches_the_wire_and_sends_the_autopilot_to_its_failsafe(monkeypatch, bad):
    import autopilot.process as ap_mod

    real_step = ap_mod.run_step
    frames = {"n": 0}

    def faulty_step(meas, refs, gains, state, dt, first, cmd, out, work):
        real_step(meas, refs, gains, state, dt, first, cmd, out, work)
        frames["n"] += 1
        if 3 <= frames["n"] <= 5:  # three frames of a broken controller, then it recovers
            cmd[0] = bad
            out[ap_mod.O_THRUST] = bad

    monkeypatch.setattr(ap_mod, "run_step", faulty_step)
    sc = scenario.load("hover")
    run_id, port = f"nf-{uuid.uuid4().hex[:8]}", busmod.free_tcp_port()
    with busmod.Bus(run_id, 1, 1, "autopilot", busmod.BusConfig.hub(port)) as bus, \
            busmod.Bus(run_id, 1, 220, "sim", busmod.BusConfig.member(port)) as sim:  # fmt: skip
        assert sim.wait_for_peer("autopilot", timeout=10) is not None
        answers = sim.subscribe("1/1/mav/HIL_ACTUATOR_CONTROLS")
        internals = sim.subscribe("1/1/mav/HELI_CTRL_POS")
        texts = sim.subscribe("1/1/mav/STATUSTEXT")
        beats = sim.subscribe("1/1/mav/HEARTBEAT")
        pilot = ap_mod.Autopilot(sc, bus)
        pilot.armed, pilot.mode = True, ap_mod.TRAJECTORY
        frames["n"] = 0  # the warm-up step does not count: frames 3-5 are the states k = 2, 3, 4
        for name in ("HIL_ACTUATOR_CONTROLS", "HELI_CTRL_POS", "STATUSTEXT"):
            assert bus.wait_for_subscriber(name, timeout=10)
        from helisitl.wire_state import state_to_odometry

        fields = np.empty(13)
        state_to_odometry(sc.x0, fields)
        cov = [float("nan")] + [0.0] * 20
        for k in range(8):
            t_us = k * sc.control_dt_us
            state = mod.MAVLink_odometry_message(t_us, 1, 12, *fields[0:3], list(fields[3:7]), *fields[7:13], cov,
                                                 cov, 0, 0, 100)  # fmt: skip
            pilot.on_state(FrameDecoder().decode(FrameEncoder(1, 220).pack(state)))  # never raises
        got = [answers.recv(timeout=5) for _ in range(8)]
        ctrl = [internals.recv(timeout=5) for _ in range(8)]
        collected = []
        while (t := texts.recv(timeout=1.0)) is not None:
            collected.append(t.text)
        critical = [b for b in beats.drain() if b.system_status == 5]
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


@pytest.mark.timeout(180)
def test_holding_late_commands_is_fault_injection_counted_per_frame_and_the_pacing_is_on_the_wire():
    run_id, port = f"dl-{uuid.uuid4().hex[:8]}", busmod.free_tcp_port()
    member = ["--run-id", run_id, *busmod.BusConfig.member(port).to_args()]
    with busmod.Bus(run_id, 250, 190, "test", busmod.BusConfig.hub(port)) as bus:
        named = bus.subscribe("1/220/mav/NAMED_VALUE_FLOAT")
        held = bus.subscribe("1/220/mav/NAMED_VALUE_INT")
        ap = subprocess.Popen([sys.executable, "-m", "autopilot.process", "--scenario", "hover",
                               "--scenario-trajectory", *member])  # fmt: skip
        try:
            from gcs.link import GcsLink

            link = GcsLink(bus)
            link.wait_heartbeat(60)
            link.arm()
            link.set_mode("trajectory")
            # a 20 us deadline: no Python round trip makes it, so (nearly) every frame holds the last command
            sim = subprocess.run([sys.executable, "-m", "simulator.process", "--scenario", "hover", "--duration", "2",
                                  "--deadline", "0.02", *member], capture_output=True, text=True,
                                 timeout=120)  # fmt: skip
            values = {}
            while (msg := named.recv(timeout=2.0)) is not None:
                values.setdefault(msg.name, []).append(msg.value)
            counts = [m.value for m in held.drain()]
        finally:
            ap.kill()
            ap.wait()
    assert sim.returncode == 0, sim.stderr
    import re

    counters = dict((k, float(v)) for v, k in re.findall(r"([\d.]+) (\w+)", sim.stdout))
    assert counters["frames"] == 1000 and counters["held"] >= 900, counters
    assert counts and counts[-1] == counters["held"], "the held count goes out as NAMED_VALUE_INT held"
    assert values["rtf"] and values["rtf_run"] and all(v > 0 for v in values["rtf"]), values
