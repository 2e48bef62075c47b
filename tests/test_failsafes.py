"""Ground-station loss: an autopilot that saw a GCS heartbeat and then lost it holds position."""

import pytest

from gcs import Vehicle
from gcs.transport import BusTransport
from helisitl.protocol.constants import HOLD, MAV_AUTOPILOT_INVALID, MAV_STATE_ACTIVE, MAV_TYPE_GCS

pytestmark = pytest.mark.slow


@pytest.mark.timeout(180)
def test_gcs_heartbeat_loss_switches_trajectory_to_hold(sitl):
    with sitl.bus() as bus:
        clock = bus.subscribe("SYSTEM_TIME")
        status = bus.subscribe("1/1/mav/STATUSTEXT")
        beats = bus.subscribe("1/1/mav/HEARTBEAT")
        sitl.start("autopilot.process", "--scenario", "hover", "--scenario-trajectory", "--gcs-timeout", "1.0")
        with Vehicle(BusTransport(bus)) as vehicle:
            vehicle.wait_heartbeat(60)
            vehicle.action.arm()
            vehicle.action.set_mode("trajectory")
        # in real time: the loss needs both clocks (1 s simulated and 1 s wall without a heartbeat)
        sim = sitl.start("simulator.process", "--scenario", "hover", "--duration", "5", "--speed", "1")
        t_sim = 0.0
        last_beat = -1.0
        while sim.poll() is None:
            msg = clock.recv(timeout=1.0)
            if msg is None:
                continue
            t_sim = msg.time_unix_usec * 1e-6
            if t_sim < 2.0 and t_sim - last_beat >= 0.2:  # a GCS beating 5 times per simulated second
                bus.publish(bus.mav.heartbeat_encode(MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE))
                last_beat = t_sim
        assert sim.returncode == 0
        texts = [m.text for m in status.drain()]
        modes = [b.custom_mode for b in beats.drain()]
    assert "FAILSAFE ground station lost: hold" in texts, texts
    assert modes and modes[-1] == HOLD
