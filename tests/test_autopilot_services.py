"""The autopilot's MAVLink services: modes, parameters, capabilities, reference updates."""

import math
import subprocess
import sys
import uuid

import pytest

from autopilot.references import AXIS_X, INVERTED, NOT_FINITE
from gcs.link import GcsLink, Refused
from helisitl import bus as busmod
from helisitl.signals import Signal, parse


@pytest.fixture(scope="module")
def autopilot():
    run_id, port = f"svc-{uuid.uuid4().hex[:8]}", busmod.free_tcp_port()
    with busmod.Bus(run_id, 255, 190, "test", busmod.BusConfig.hub(port)) as bus:
        proc = subprocess.Popen([sys.executable, "-m", "autopilot.process", "--run-id", run_id, "--scenario", "paper",
                                 *busmod.BusConfig.member(port).to_args()])  # fmt: skip
        try:
            link = GcsLink(bus, timeout=10.0)
            beat = link.wait_heartbeat(60)
            yield bus, link, beat
        finally:
            proc.kill()
            proc.wait()


def test_heartbeat_identifies_a_generic_helicopter_in_standby(autopilot):
    _, _, beat = autopilot
    assert (beat.type, beat.autopilot, beat.custom_mode) == (4, 0, 0)  # HELICOPTER, GENERIC, standby
    assert not beat.base_mode & 128  # disarmed


def test_trajectory_mode_is_denied_until_a_trajectory_arrives_then_accepted(autopilot):
    _, link, _ = autopilot
    with pytest.raises(Refused, match="denied"):
        link.set_mode("trajectory")
    for axis in (0, 1, 2, 5):
        link.set_trajectory(axis, Signal(3.0))
    link.set_mode("trajectory")
    link.set_mode("standby")


def test_invalid_boundary_is_refused_and_the_old_one_stays(autopilot):
    bus, link, _ = autopilot
    with pytest.raises(Refused) as exc:
        link.set_boundary(AXIS_X, parse("14"), parse("3"))
    assert exc.value.code == INVERTED
    acks = bus.subscribe("1/1/mav/HELI_BOUNDARY_ACK")
    zeros = [0.0, 0.0, 0.0]
    # our own Signal refuses NaN, so send the frame a careless script would
    bus.publish(bus.mav.heli_boundary_encode(1, 1, 77, AXIS_X, 0, math.nan, 0, zeros, zeros, zeros, 14.0, 0,
                                             zeros, zeros, zeros))  # fmt: skip
    ack = acks.recv(timeout=10)
    assert ack is not None and ack.seq == 77 and ack.result == NOT_FINITE
    replies = bus.subscribe("1/1/mav/HELI_BOUNDARY")
    bus.publish(bus.mav.heli_boundary_request_encode(1, 1, AXIS_X))
    reply = replies.recv(timeout=10)
    assert reply is not None and reply.axis == AXIS_X
    # still the paper scenario's X bounds: 3 + 0.6 cos(0.02 t) - sin(0.2 t) .. 14 + sin(0.1 t)
    assert reply.lower_c == 3.0 and reply.upper_c == 14.0 and reply.upper_n_terms == 1


def test_parameters_read_and_set_with_refusals(autopilot):
    bus, _, _ = autopilot
    values = bus.subscribe("1/1/mav/PARAM_VALUE")

    def exchange(msg):
        bus.publish(msg)
        reply = values.recv(timeout=10)
        assert reply is not None
        return reply

    assert exchange(bus.mav.param_request_read_encode(1, 1, b"H12", -1)).param_value == pytest.approx(1.78)
    assert exchange(bus.mav.param_set_encode(1, 1, b"H12", 3.0, 9)).param_value == pytest.approx(3.0)
    assert exchange(bus.mav.param_set_encode(1, 1, b"MASS", 1.0, 9)).param_value == pytest.approx(800.0)  # read-only
    assert exchange(bus.mav.param_set_encode(1, 1, b"H12", -1.0, 9)).param_value == pytest.approx(3.0)  # invalid


def test_autopilot_version_advertises_mavlink2_and_mission_int(autopilot):
    bus, link, _ = autopilot
    versions = bus.subscribe("1/1/mav/AUTOPILOT_VERSION")
    link.command(512, 148.0)  # MAV_CMD_REQUEST_MESSAGE AUTOPILOT_VERSION
    reply = versions.recv(timeout=10)
    assert reply is not None and reply.capabilities & 8192 and reply.capabilities & 4


def test_unknown_command_is_unsupported(autopilot):
    _, link, _ = autopilot
    with pytest.raises(Refused, match="unsupported"):
        link.command(31000)
