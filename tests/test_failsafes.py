"""Ground-station loss: an autopilot that saw a GCS heartbeat and then lost it holds position."""

import subprocess
import sys
import uuid

import pytest

from gcs.link import GcsLink
from helisitl import bus as busmod

MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID = 6, 8


@pytest.mark.timeout(180)
def test_gcs_heartbeat_loss_switches_trajectory_to_hold():
    run_id, port = f"gcs-{uuid.uuid4().hex[:8]}", busmod.free_tcp_port()
    member = ["--run-id", run_id, *busmod.BusConfig.member(port).to_args()]
    with busmod.Bus(run_id, 255, 190, "test", busmod.BusConfig.hub(port)) as bus:
        clock = bus.subscribe("SYSTEM_TIME")
        status = bus.subscribe("1/1/mav/STATUSTEXT")
        beats = bus.subscribe("1/1/mav/HEARTBEAT")
        ap = subprocess.Popen([sys.executable, "-m", "autopilot.process", "--scenario", "hover",
                               "--scenario-trajectory", "--gcs-timeout", "1.0", *member])  # fmt: skip
        sim = None
        try:
            link = GcsLink(bus)
            link.wait_heartbeat(60)
            link.arm()
            link.set_mode("trajectory")
            # in real time: the loss needs both clocks (1 s simulated and 1 s wall without a heartbeat)
            sim = subprocess.Popen([sys.executable, "-m", "simulator.process", "--scenario", "hover",
                                    "--duration", "5", "--speed", "1", *member], stdout=subprocess.DEVNULL)  # fmt: skip
            t_sim = 0.0
            last_beat = -1.0
            while sim.poll() is None:
                msg = clock.recv(timeout=1.0)
                if msg is None:
                    continue
                t_sim = msg.time_unix_usec * 1e-6
                if t_sim < 2.0 and t_sim - last_beat >= 0.2:  # a GCS beating 5 times per simulated second
                    bus.publish(bus.mav.heartbeat_encode(MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, 4))
                    last_beat = t_sim
            assert sim.returncode == 0
            texts = [m.text for m in status.drain()]
            modes = [b.custom_mode for b in beats.drain()]
        finally:
            for p in (sim, ap):
                if p is not None:
                    p.kill()
                    p.wait()
    assert "FAILSAFE ground station lost: hold" in texts, texts
    assert modes and modes[-1] == 2  # HOLD
