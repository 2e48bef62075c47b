"""The autopilot's MAVLink services: modes, parameters, capabilities, reference updates."""

import math

import pytest

from gcs import Refused, Vehicle
from gcs.transport import BusTransport
from helisitl.core.signals import Signal, parse
from helisitl.protocol import constants as c
from helisitl.protocol.constants import AXIS_X
from helisitl.protocol.constants import HELI_RESULT_INVERTED as INVERTED
from helisitl.protocol.constants import HELI_RESULT_NOT_FINITE as NOT_FINITE

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def autopilot(module_sitl):
    """(bus, vehicle, its first HEARTBEAT): an autopilot alone on the paper scenario, no simulator."""
    with module_sitl.bus() as bus:
        module_sitl.start("autopilot.process", "--scenario", "paper")
        with Vehicle(BusTransport(bus)) as vehicle:
            beat = vehicle.wait_heartbeat(60)
            yield bus, vehicle, beat


def test_heartbeat_identifies_a_generic_helicopter_in_standby(autopilot):
    _, _, beat = autopilot
    assert (beat.type, beat.autopilot, beat.custom_mode) == (c.MAV_TYPE_HELICOPTER, c.MAV_AUTOPILOT_GENERIC, c.STANDBY)
    assert not beat.base_mode & c.MAV_MODE_FLAG_SAFETY_ARMED  # disarmed


def test_trajectory_mode_is_denied_until_a_trajectory_arrives_then_accepted(autopilot):
    _, link, _ = autopilot
    with pytest.raises(Refused, match="denied"):
        link.action.set_mode("trajectory")
    for axis in c.TRAJECTORY_AXES:
        link.trajectory.set(axis, Signal(3.0))
    link.action.set_mode("trajectory")
    link.action.set_mode("standby")


def test_invalid_boundary_is_refused_and_the_old_one_stays(autopilot):
    bus, link, _ = autopilot
    with pytest.raises(Refused) as exc:
        link.boundaries.set(AXIS_X, parse("14"), parse("3"))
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

    def set_param(name, value):
        return exchange(bus.mav.param_set_encode(1, 1, name, value, c.MAV_PARAM_TYPE_REAL32)).param_value

    assert set_param(b"H12", 3.0) == pytest.approx(3.0)
    assert set_param(b"MASS", 1.0) == pytest.approx(800.0)  # read-only
    assert set_param(b"H12", -1.0) == pytest.approx(3.0)  # invalid


def test_autopilot_version_advertises_mavlink2_and_mission_int(autopilot):
    bus, link, _ = autopilot
    versions = bus.subscribe("1/1/mav/AUTOPILOT_VERSION")
    link.command(c.CMD_REQUEST_MESSAGE, float(c.MSG_AUTOPILOT_VERSION))
    reply = versions.recv(timeout=10)
    assert reply is not None and reply.capabilities & c.CAPABILITIES == c.CAPABILITIES


def test_unknown_command_is_unsupported(autopilot):
    _, link, _ = autopilot
    with pytest.raises(Refused, match="unsupported"):
        link.command(31000)


def test_one_senders_messages_are_handled_in_the_order_sent_across_names(autopilot):
    """MAVSDK closes its download with MISSION_ACK and sends MISSION_COUNT at once: read from one
    subscription per name, the ACK could be handled second. Here a cancellation (MISSION_ACK
    OPERATION_CANCELLED) comes between two MISSION_COUNTs: handled out of order it would cancel the
    second upload, whose items would then be refused."""
    bus, _, _ = autopilot
    requests = bus.subscribe("1/1/mav/MISSION_REQUEST_INT")
    acks = bus.subscribe("1/1/mav/MISSION_ACK")
    counts = bus.subscribe("1/1/mav/MISSION_COUNT")
    for round_ in range(5):  # back to back, as a client does
        bus.publish(bus.mav.mission_request_list_encode(1, 1, c.MISSION_TYPE_MISSION))
        assert counts.recv(timeout=10) is not None
        bus.publish(bus.mav.mission_ack_encode(1, 1, c.MISSION_ACCEPTED, c.MISSION_TYPE_MISSION))  # download done
        bus.publish(bus.mav.mission_count_encode(1, 1, 3, c.MISSION_TYPE_MISSION))  # an upload at once,
        bus.publish(bus.mav.mission_ack_encode(1, 1, c.TAKEN["MAV_MISSION_OPERATION_CANCELLED"],
                                               c.MISSION_TYPE_MISSION))  # given up, # fmt: skip
        bus.publish(bus.mav.mission_count_encode(1, 1, 3, c.MISSION_TYPE_MISSION))  # and started again
        seqs = []
        while len(seqs) < 4 and (request := requests.recv(timeout=10)) is not None:
            seqs.append(request.seq)
            if len(seqs) >= 2:
                bus.publish(bus.mav.mission_item_int_encode(1, 1, request.seq, c.FRAME_LOCAL_NED, c.NAV_WAYPOINT, 0,
                                                            1, 0, 0.5, 0, math.nan, (6 + request.seq) * 10_000, 0,
                                                            -8.0))  # fmt: skip
        assert seqs == [0, 0, 1, 2], round_  # item 0 for each COUNT, then the second upload's items
        ack = acks.recv(timeout=10)
        assert ack is not None and ack.type == c.MISSION_ACCEPTED, round_
    bus.publish(bus.mav.mission_clear_all_encode(1, 1, c.MISSION_TYPE_MISSION))
    assert acks.recv(timeout=10).type == c.MISSION_ACCEPTED


def test_mavsdk_style_commands_with_nan_are_answered(autopilot):
    bus, _, _ = autopilot
    answers = bus.subscribe("1/1/mav/COMMAND_ACK")
    origins = bus.subscribe("1/1/mav/GPS_GLOBAL_ORIGIN")
    nan = math.nan
    bus.publish(bus.mav.command_long_encode(1, 1, c.CMD_REQUEST_MESSAGE, 0, c.MSG_GPS_GLOBAL_ORIGIN, *[nan] * 6))
    ack = answers.recv(timeout=10)
    assert ack is not None and (ack.command, ack.result) == (c.CMD_REQUEST_MESSAGE, c.MAV_RESULT_ACCEPTED)
    assert origins.recv(timeout=10) is not None
    bus.publish(bus.mav.command_long_encode(1, 1, c.CMD_ARM_DISARM, 0, 0.0, *[nan] * 6))  # disarm on the ground
    ack = answers.recv(timeout=10)
    assert ack is not None and (ack.command, ack.result) == (c.CMD_ARM_DISARM, c.MAV_RESULT_ACCEPTED)
