"""Simulator and autopilot started by hand (no launcher) in lockstep reproduce the in-process run."""

import subprocess
import sys
import uuid

import numpy as np
import pytest

from gcs.link import GcsLink
from helisitl.protocol.constants import GCS_COMPID
from helisitl.run import inprocess, scenario
from helisitl.transport import bus as busmod


@pytest.mark.timeout(240)
def test_two_processes_in_lockstep_fly_the_in_process_trajectory_bit_for_bit():
    duration, seed = 1.0, 3
    run_id = f"lockstep-{uuid.uuid4().hex[:8]}"
    port = busmod.free_tcp_port()
    member = busmod.BusConfig.member(port).to_args()
    states = {}
    with busmod.Bus(run_id, sysid=250, compid=GCS_COMPID, name="test", config=busmod.BusConfig.hub(port)) as bus:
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
    ref = inprocess.run(scenario.load("paper"), duration=duration, seed=seed)
    n = len(ref.t)
    assert sorted(states) == [k * 1000 for k in range(n)], "every step's state arrived once per stamp"
    got = np.array([states[k * 1000] for k in range(n)], dtype=np.float32)
    assert np.array_equal(got, ref.meas[:, 0:3])
