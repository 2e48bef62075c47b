"""Simulator and autopilot started by hand (no launcher) in lockstep reproduce the in-process run."""

import subprocess
import sys
import uuid

import numpy as np
import pytest

from gcs.link import GcsLink
from helisitl import bus as busmod
from helisitl import inprocess, scenario


@pytest.mark.timeout(240)
def test_two_processes_in_lockstep_fly_the_in_process_trajectory_bit_for_bit():
    duration, seed = 1.0, 3
    run_id = f"lockstep-{uuid.uuid4().hex[:8]}"
    port = busmod.free_tcp_port()
    member = busmod.BusConfig.member(port).to_args()
    states = {}
    with busmod.Bus(run_id, sysid=250, compid=190, name="test", config=busmod.BusConfig.hub(port)) as bus:
        sub = bus.subscribe("ODOMETRY", capacity=1 << 16)
        common = ["--run-id", run_id, "--scenario", "paper", *member]
        ap = subprocess.Popen([sys.executable, "-m", "autopilot.process", "--scenario-trajectory", *common])
        link = GcsLink(bus)
        link.wait_heartbeat(60)
        link.arm()
        link.set_mode("trajectory")
        sim = subprocess.Popen([sys.executable, "-m", "simulator.process", *common, "--duration", str(duration),
                                "--seed", str(seed)])  # fmt: skip
        try:
            assert sim.wait(timeout=200) == 0
            while (msg := sub.recv(timeout=2.0)) is not None:
                states[msg.time_usec] = (msg.x, msg.y, msg.z)
        finally:
            for p in (sim, ap):
                p.kill()
                p.wait()
    sc = scenario.load("paper")
    ref = inprocess.run(sc, duration=duration, seed=seed)
    n, frame_us = len(ref.t), sc.control_dt_us  # one state per control frame (the plant sub-steps between)
    assert sorted(states) == [k * frame_us for k in range(n)], "every frame's state arrived once per stamp"
    got = np.array([states[k * frame_us] for k in range(n)], dtype=np.float32)
    assert np.array_equal(got, ref.meas[:, 0:3])
