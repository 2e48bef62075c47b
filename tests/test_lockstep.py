"""Simulator and autopilot started by hand (no launcher) in lockstep reproduce the in-process run."""

import numpy as np
import pytest

from gcs import Vehicle
from gcs.transport import BusTransport
from helisitl.run import inprocess, scenario

pytestmark = pytest.mark.slow


@pytest.mark.timeout(240)
def test_two_processes_in_lockstep_fly_the_in_process_trajectory_bit_for_bit(sitl):
    duration, seed = 1.0, 3
    states = {}
    with sitl.bus(sysid=250) as bus:
        sub = bus.subscribe("ODOMETRY", capacity=1 << 16)
        sitl.start("autopilot.process", "--scenario", "paper", "--scenario-trajectory")
        with Vehicle(BusTransport(bus)) as vehicle:
            vehicle.wait_heartbeat(60)
            vehicle.action.arm()
            vehicle.action.set_mode("trajectory")
        sim = sitl.start("simulator.process", "--scenario", "paper", "--duration", str(duration), "--seed", str(seed))
        assert sim.wait(timeout=200) == 0
        while (msg := sub.recv(timeout=2.0)) is not None:
            states[msg.time_usec] = (msg.x, msg.y, msg.z)
    sc = scenario.load("paper")
    ref = inprocess.run(sc, duration=duration, seed=seed)
    n, frame_us = len(ref.t), sc.control_dt_us  # one state per control frame (the plant sub-steps between)
    assert sorted(states) == [k * frame_us for k in range(n)], "every frame's state arrived once per stamp"
    got = np.array([states[k * frame_us] for k in range(n)], dtype=np.float32)
    assert np.array_equal(got, ref.meas[:, 0:3])
