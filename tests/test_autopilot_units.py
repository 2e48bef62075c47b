"""The autopilot's sans-IO services, each on its own: decoded messages in, replies and texts out, no bus."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from autopilot.laws import gains as gains_mod
from autopilot.services import events
from autopilot.services import reference_table as refs_mod
from autopilot.services.commands import CommandService
from autopilot.services.events import HEARTBEAT_NOW, Refusal, reply
from autopilot.services.failsafes import Failsafes
from autopilot.services.parameter_protocol import ParameterService
from autopilot.services.reference_updates import ReferenceService
from autopilot.services.telemetry import STREAM_US, Telemetry, global_position, heartbeat
from helisitl.core import scenario as scenario_core
from helisitl.protocol import constants as c
from helisitl.protocol import dialect
from helisitl.protocol.codec import fields_from_row

MAV = dialect.new_mav(c.GCS_SYSID, c.GCS_COMPID)


def received(encoded, src=(c.GCS_SYSID, c.GCS_COMPID)):
    """An encoded message as the autopilot receives it (decoded, with its source ids)."""
    return MAV.decode(bytearray(encoded.pack(dialect.new_mav(*src))))


def encodable(replies):
    """Every reply must encode with the dialect: the process sends them as they are."""
    return [getattr(MAV, r.name.lower() + "_encode")(**r.fields).pack(MAV) for r in replies]


# -- commands -------------------------------------------------------------------------------------
class FakeVehicle:
    def __init__(self, mode_result=c.MAV_RESULT_ACCEPTED):
        self.calls, self.mode_result = [], mode_result
        self.intervals = {}

    def arm(self, arm, force=False):
        self.calls.append(("arm", arm, force))
        return c.MAV_RESULT_ACCEPTED, []

    def set_mode(self, mode):
        self.calls.append(("mode", mode))
        return self.mode_result, []

    def start_mission(self, first, last=0):
        self.calls.append(("start", first, last))
        return c.MAV_RESULT_DENIED, []

    def set_mission_current(self, seq, reset=False):
        self.calls.append(("current", seq, reset))
        return (c.MAV_RESULT_ACCEPTED if seq < 3 else c.MAV_RESULT_FAILED), []

    def message_now(self, name):
        self.calls.append(("message", name))
        return [reply("GPS_GLOBAL_ORIGIN", 1, 2, 3, 0)] if name == "GPS_GLOBAL_ORIGIN" else None

    def set_message_interval(self, name, us):
        self.calls.append(("interval", name, us))
        self.intervals[name] = us
        return None if us >= 0 else "no"

    def message_interval(self, name):
        return self.intervals.get(name, 0)


def answer(svc, msg):
    """(the replies, whether the HEARTBEAT goes out now) of a command: its effects, in order."""
    out = svc.handle(msg)
    return events.replies(out), HEARTBEAT_NOW in out


def command(cmd, *params):
    p = list(params) + [0.0] * (7 - len(params))
    return received(MAV.command_long_encode(1, 1, cmd, 0, *p))


def test_commands_apply_through_the_vehicle_and_are_acked_with_its_result():
    v = FakeVehicle(mode_result=c.MAV_RESULT_DENIED)
    svc = CommandService(v, v)
    replies, beat = answer(svc, command(c.CMD_ARM_DISARM, 1.0))
    assert v.calls == [("arm", True, False)] and beat
    assert replies[0].name == "COMMAND_ACK" and replies[0].fields["result"] == c.MAV_RESULT_ACCEPTED
    assert (replies[0].fields["target_system"], replies[0].fields["target_component"]) == (c.GCS_SYSID, c.GCS_COMPID)
    replies, _ = answer(svc, command(c.CMD_DO_SET_MODE, float(c.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), c.HOLD))
    assert v.calls[-1] == ("mode", c.HOLD) and replies[0].fields["result"] == c.MAV_RESULT_DENIED
    replies, _ = answer(svc, command(c.CMD_DO_SET_MODE, 0.0, c.HOLD))  # no custom-mode flag: not ours
    assert replies[0].fields["result"] == c.MAV_RESULT_UNSUPPORTED and v.calls[-1] == ("mode", c.HOLD)
    assert answer(svc, command(c.CMD_MISSION_START, 2.0))[0][0].fields["result"] == c.MAV_RESULT_DENIED
    # an item out of range: MAV_RESULT_FAILED, as common.xml says of DO_SET_MISSION_CURRENT
    assert answer(svc, command(c.CMD_DO_SET_MISSION_CURRENT, 5.0))[0][0].fields["result"] == c.MAV_RESULT_FAILED
    assert v.calls[-2:] == [("start", 2, 0), ("current", 5, False)]
    assert answer(svc, command(31000))[0][0].fields["result"] == c.MAV_RESULT_UNSUPPORTED
    encodable(replies)


NAN = math.nan


def test_nan_in_a_parameter_the_command_does_not_read_is_ignored_as_mavsdk_sends_it():
    """MAVSDK fills what a command does not use with NaN: every command of its start was DENIED."""
    v = FakeVehicle()
    svc = CommandService(v, v)
    rest = [NAN] * 5  # params 3-7
    mavsdk = [  # (command, params as MAVSDK 4.1 sends them) -> what the vehicle is asked
        ((c.CMD_REQUEST_MESSAGE, c.MSG_GPS_GLOBAL_ORIGIN, NAN, *rest), ("message", "GPS_GLOBAL_ORIGIN")),
        ((c.CMD_ARM_DISARM, 0.0, NAN, *rest), ("arm", False, False)),
        ((c.CMD_ARM_DISARM, 1.0, c.ARM_FORCE_MAGIC, *rest), ("arm", True, True)),
        ((c.CMD_DO_SET_MODE, 1.0, c.HOLD, *rest), ("mode", c.HOLD)),
        ((c.CMD_SET_MESSAGE_INTERVAL, c.MSG_HEARTBEAT, 5e5, *rest), ("interval", "HEARTBEAT", 500000)),
        ((c.CMD_DO_SET_MISSION_CURRENT, 1.0, NAN, *rest), ("current", 1, False)),
    ]  # fmt: skip
    for (cmd, *params), call in mavsdk:
        replies, _ = answer(svc, command(cmd, *params))
        assert replies[0].fields["result"] == c.MAV_RESULT_ACCEPTED and v.calls[-1] == call, (cmd, params)
    replies, _ = answer(svc, command(c.CMD_REQUEST_MESSAGE, c.MSG_GPS_GLOBAL_ORIGIN, *[NAN] * 6))
    assert [r.name for r in replies] == ["COMMAND_ACK", "GPS_GLOBAL_ORIGIN"]  # the ack, then the message
    encodable(replies)


@pytest.mark.parametrize("cmd, params, index", [
    (c.CMD_ARM_DISARM, (1.0, 0.0), 0),  # arm
    (c.CMD_ARM_DISARM, (1.0, 0.0), 1),  # force: NaN is "not forced", inf is nothing
    (c.CMD_DO_SET_MODE, (1.0, c.HOLD), 1),  # the custom mode
    (c.CMD_REQUEST_MESSAGE, (c.MSG_AUTOPILOT_VERSION,), 0),  # the message id
    (c.CMD_SET_MESSAGE_INTERVAL, (c.MSG_HEARTBEAT, 1e6), 1),  # the interval
    (c.CMD_MISSION_START, (0.0, 0.0), 0),  # the first item
])  # fmt: skip
def test_a_non_finite_value_in_a_parameter_the_command_reads_is_denied_and_changes_nothing(cmd, params, index):
    for bad in (math.inf, -math.inf) + (() if index == 1 and cmd == c.CMD_ARM_DISARM else (NAN,)):
        v = FakeVehicle()
        p = list(params) + [0.0] * (7 - len(params))
        p[index] = bad
        replies, _ = answer(CommandService(v, v), command(cmd, *p))
        assert [(r.name, r.fields["result"]) for r in replies] == [("COMMAND_ACK", c.MAV_RESULT_DENIED)]
        assert v.calls == [] and v.intervals == {}


def test_off_spec_whole_numbers_are_denied():
    v = FakeVehicle()
    svc = CommandService(v, v)
    for params in ((2.0,), (0.5,), (1.0, 1.0), (0.0, 21195.0)):  # ARM 0/1, force 0/21196
        assert answer(svc, command(c.CMD_ARM_DISARM, *params))[0][0].fields["result"] == c.MAV_RESULT_DENIED
    for target in (3.0, -1.0, 0.5):  # REQUEST_MESSAGE's response target 0, 1, 2
        p = (c.MSG_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, target)
        assert answer(svc, command(c.CMD_REQUEST_MESSAGE, *p))[0][0].fields["result"] == c.MAV_RESULT_DENIED
    assert v.calls == []


def test_every_command_is_answered_with_exactly_one_ack_also_as_command_int():
    v = FakeVehicle()
    svc = CommandService(v, v)
    for cmd in (*c_commands(), 31000, 0, 65535):
        long_replies, _ = answer(svc, command(cmd, *[NAN] * 7))
        int_replies, _ = answer(svc, received(MAV.command_int_encode(1, 1, 0, cmd, 0, 0, *[NAN] * 4, 0, 0, NAN)))
        for replies in (long_replies, int_replies):
            assert [r.name for r in replies].count("COMMAND_ACK") == 1 and replies[0].fields["command"] == cmd


def c_commands():
    from autopilot.services.commands import COMMANDS

    return tuple(COMMANDS)


def test_request_message_sends_what_the_vehicle_can_and_denies_the_rest():
    v = FakeVehicle()
    svc = CommandService(v, v, sysid=7)
    replies, _ = answer(svc, command(c.CMD_REQUEST_MESSAGE, float(c.MSG_AUTOPILOT_VERSION)))
    assert [r.name for r in replies] == ["COMMAND_ACK", "AUTOPILOT_VERSION"]
    version = replies[1].fields
    assert version["capabilities"] == c.CAPABILITIES and version["uid"] & 0xFF == 7 and version["uid"] >> 8
    encodable(replies)
    param_value = dialect.message_classes()["PARAM_VALUE"].id  # a protocol answer, not sent on request
    protocol_version = 300  # PROTOCOL_VERSION's id upstream: not in this dialect, so the vehicle cannot send it
    for msg_id in (param_value, protocol_version, 99999, -1):
        replies, _ = answer(svc, command(c.CMD_REQUEST_MESSAGE, float(msg_id)))
        assert [(r.name, r.fields["result"]) for r in replies] == [("COMMAND_ACK", c.MAV_RESULT_DENIED)], msg_id
    replies, _ = answer(svc, command(c.CMD_REQUEST_CAPABILITIES, 1.0, *[NAN] * 6))
    assert [r.name for r in replies] == ["COMMAND_ACK", "AUTOPILOT_VERSION"]


def test_message_intervals_are_set_and_reported():
    v = FakeVehicle()
    svc = CommandService(v, v)
    assert answer(svc, command(c.CMD_SET_MESSAGE_INTERVAL, c.MSG_HEARTBEAT, 2e6))[0][0].fields["result"] == 0
    replies, _ = answer(svc, command(c.CMD_GET_MESSAGE_INTERVAL, c.MSG_HEARTBEAT))
    assert replies[1].name == "MESSAGE_INTERVAL" and replies[1].fields == {"message_id": 0, "interval_us": 2_000_000}
    replies, _ = answer(svc, command(c.CMD_REQUEST_MESSAGE, c.MSG_MESSAGE_INTERVAL, c.MSG_HEARTBEAT))
    assert replies[1].fields == {"message_id": c.MSG_HEARTBEAT, "interval_us": 2_000_000}
    out = svc.handle(command(c.CMD_SET_MESSAGE_INTERVAL, c.MSG_HEARTBEAT, -2))  # the vehicle says why not
    (ack, refusal) = out  # after the ack, why: said at most once a quiet period
    assert ack.fields["result"] == c.MAV_RESULT_DENIED and isinstance(refusal, Refusal) and "no" in refusal.text
    encodable(replies)


def test_set_mode_message_needs_the_custom_mode_flag():
    v = FakeVehicle()
    replies, beat = answer(CommandService(v, v), received(MAV.set_mode_encode(1, 0, c.HOLD)))
    assert replies[0].fields["result"] == c.MAV_RESULT_UNSUPPORTED and not beat and v.calls == []
    replies, beat = answer(CommandService(v, v), received(MAV.set_mode_encode(1, 1, c.HOLD)))
    assert (
        replies[0].fields["command"] == c.MSG_SET_MODE and beat
    )  # acked as ArduPilot does: ground stations wait for it
    assert v.calls == [("mode", c.HOLD)]


# -- parameters -----------------------------------------------------------------------------------
def test_parameters_read_set_and_refuse():
    svc = ParameterService(gains_mod.from_mapping())
    replies, _ = svc.answer(received(MAV.param_request_list_encode(1, 1)))
    assert len(replies) > 40 and {r.fields["param_count"] for r in replies} == {len(replies)}
    replies, texts = svc.answer(received(MAV.param_set_encode(1, 1, b"H12", 3.0, c.MAV_PARAM_TYPE_REAL32)))
    assert svc.gains.h12 == 3.0 and replies[0].fields["param_value"] == 3.0 and "H12 = 3" in texts[0].text
    replies, texts = svc.answer(received(MAV.param_set_encode(1, 1, b"H12", -1.0, c.MAV_PARAM_TYPE_REAL32)))
    assert svc.gains.h12 == 3.0 and replies[0].fields["param_value"] == 3.0  # refused: unchanged
    assert texts[0].severity == c.SEVERITY_WARNING and texts[0].text.startswith("param refused")
    replies, _ = svc.answer(received(MAV.param_request_read_encode(1, 1, b"MASS", -1)))
    assert replies[0].fields["param_value"] == pytest.approx(800.0)
    encodable(replies)


# -- references -----------------------------------------------------------------------------------
def paper_references():
    return refs_mod.References.from_table(refs_mod.reference_table(scenario_core.parse_file("paper")))


def test_boundary_updates_are_acked_and_a_refusal_is_reported():
    svc = ReferenceService(paper_references())
    zeros = [0.0] * 3
    good = received(MAV.heli_boundary_encode(1, 1, 7, c.AXIS_X, 0, 2.0, 0, zeros, zeros, zeros, 15.0, 0, zeros,
                                             zeros, zeros))  # fmt: skip
    replies, texts = svc.answer(good, 1_000_000)
    assert replies[0].name == "HELI_BOUNDARY_ACK" and replies[0].fields["result"] == c.HELI_RESULT_ACCEPTED
    assert texts == []
    bad = received(MAV.heli_boundary_encode(1, 1, 8, c.AXIS_X, 0, 15.0, 0, zeros, zeros, zeros, 2.0, 0, zeros,
                                            zeros, zeros))  # fmt: skip
    replies, texts = svc.answer(bad, 1_000_000)
    assert replies[0].fields["result"] == c.HELI_RESULT_INVERTED and "boundary X refused" in texts[0].text
    svc.refs.activate(1_000_000)
    replies, _ = svc.answer(received(MAV.heli_boundary_request_encode(1, 1, c.AXIS_ALL)), 1_000_000)
    assert [r.fields["axis"] for r in replies] == list(range(6))
    assert replies[0].fields["lower_c"] == 2.0 and replies[0].fields["upper_c"] == 15.0  # the good update
    encodable(replies)


def test_a_trajectory_update_is_acked_with_its_axis():
    svc = ReferenceService(paper_references())
    c0, n, a, w, p = fields_from_row(np.array([5.0, 0] + [0.0] * 9))
    replies, _ = svc.answer(received(MAV.heli_trajectory_encode(1, 1, 3, c.AXIS_PSI, 0, c0, n, a, w, p)), 0)
    assert (replies[0].fields["axis"], replies[0].fields["result"]) == (c.AXIS_PSI, c.HELI_RESULT_ACCEPTED)


# -- failsafes ------------------------------------------------------------------------------------
def test_state_loss_holds_after_the_gap_and_clears_on_the_next_state():
    fs = Failsafes(state_gap_us=100_000, gcs_timeout_us=1_000_000)
    assert fs.on_clock(1_050_000, last_state_us=1_000_000) == (False, [])
    holding, texts = fs.on_clock(1_120_000, last_state_us=1_000_000)
    assert holding and fs.state_lost and texts[0].severity == c.SEVERITY_CRITICAL and "0.12 s" in texts[0].text
    assert fs.on_clock(1_200_000, last_state_us=1_000_000) == (True, [])  # reported once
    assert fs.on_state(1_300_000)[0].text == "state restored at t=1.30 s" and not fs.state_lost
    assert fs.on_state(1_301_000) == []


def test_a_gap_in_the_states_own_stamps_is_a_state_loss_reported_and_ended_even_without_the_clock():
    """The clock (SYSTEM_TIME) and the state (the lockstep line) travel different sessions: a gap's ticks
    may come after the state that ends it (CI, session 4: the failsafe went unreported)."""
    fs = Failsafes(state_gap_us=100_000, gcs_timeout_us=1_000_000)
    assert fs.on_state(1_004_000, last_state_us=1_000_000) == []
    lost, restored = fs.on_state(1_500_000, last_state_us=1_004_000)
    assert lost.severity == c.SEVERITY_CRITICAL and lost.text.startswith("FAILSAFE no state for 0.50 s")
    assert restored.text == "state restored at t=1.50 s" and not fs.state_lost
    assert fs.on_clock(1_510_000, last_state_us=1_500_000) == (False, [])  # the late ticks: nothing again
    fs.on_clock(1_700_000, last_state_us=1_500_000)  # a loss the clock saw first is reported once
    assert [s.text for s in fs.on_state(1_800_000, last_state_us=1_500_000)] == ["state restored at t=1.80 s"]


def test_a_ground_station_is_lost_once_after_its_heartbeats_stop():
    fs = Failsafes(state_gap_us=100_000, gcs_timeout_us=1_000_000)
    assert not fs.gcs_lost(5_000_000)  # never heard: nothing to lose
    fs.on_gcs_heartbeat(1_000_000)
    assert not fs.gcs_lost(2_000_000)
    assert fs.gcs_lost(2_000_001) and not fs.gcs_lost(9_000_000)


def test_a_ground_station_is_lost_only_when_both_clocks_say_so():
    fs = Failsafes(state_gap_us=100_000, gcs_timeout_us=1_000_000)
    fs.on_gcs_heartbeat(1_000_000, wall_s=50.0)
    # a lockstep run at 10x: 5 simulated s between 1 Hz heartbeats of wall time is no loss
    assert not fs.gcs_lost(6_000_000, wall_s=50.5)
    assert fs.gcs_lost(6_000_000, wall_s=51.01) and not fs.gcs_lost(7_000_000, wall_s=60.0)  # once
    fs.on_gcs_heartbeat(8_000_000, wall_s=61.0)
    assert not fs.gcs_lost(8_500_000, wall_s=70.0)  # a stalled simulator: wall time alone is no loss


def test_a_controller_output_that_does_not_fit_the_wire_is_critical_until_one_fits_again():
    fs = Failsafes(state_gap_us=100_000, gcs_timeout_us=1_000_000)
    assert fs.on_controller_output(1_000_000, fits=True) == [] and not fs.critical
    entered = fs.on_controller_output(1_002_000, fits=False)
    assert fs.ctrl_fault and fs.critical and entered[0].severity == c.SEVERITY_CRITICAL
    assert entered[0].text.startswith("FAILSAFE controller output not finite at t=1.00 s")
    assert fs.on_controller_output(1_004_000, fits=False) == []  # reported once per episode
    assert fs.on_controller_output(1_006_000, fits=True)[0].text == "controller output finite again at t=1.01 s"
    assert not fs.critical
    assert heartbeat(c.TRAJECTORY, armed=True, state_lost=False, ctrl_fault=True).fields["system_status"] == (
        c.MAV_STATE_CRITICAL
    )


# -- telemetry ------------------------------------------------------------------------------------
def test_telemetry_goes_out_at_its_rates_in_simulated_time():
    tel = Telemetry()
    counts = {}
    link = SimpleNamespace(frames_ok=1, bad_crc=0, bad_length=0, bad_signature=0, unknown_id=0)
    m, controls = np.zeros(12), np.zeros(16)

    def mission_current():
        return reply("MISSION_CURRENT", 0, 0, c.MISSION_STATE_NO_MISSION, 0)

    for k in range(2000):  # 2 s at 1 kHz
        for r in tel.tick(k * 1000, m, controls, mode=c.TRAJECTORY, armed=True, state_lost=False, active=True,
                          mission_current=mission_current, link=link):  # fmt: skip
            counts[r.name] = counts.get(r.name, 0) + 1
    assert counts["HEARTBEAT"] == 2 and counts["MISSION_CURRENT"] == 2 and counts["HELI_LINK_STATS"] == 2
    assert counts["ATTITUDE"] == counts["LOCAL_POSITION_NED"] == 2_000_000 // STREAM_US["ATTITUDE"]
    assert counts["GLOBAL_POSITION_INT"] == 20 and counts["VFR_HUD"] == 8


def test_heartbeat_says_mode_armed_and_critical():
    beat = heartbeat(c.HOLD, armed=True, state_lost=True).fields
    assert beat["custom_mode"] == c.HOLD and beat["base_mode"] & c.MAV_MODE_FLAG_SAFETY_ARMED
    assert beat["system_status"] == c.MAV_STATE_CRITICAL and beat["type"] == c.MAV_TYPE_HELICOPTER
    assert heartbeat(c.STANDBY, armed=False, state_lost=False).fields["system_status"] == c.MAV_STATE_STANDBY


def test_global_position_is_the_flat_earth_offset_and_never_overflows():
    origin = (47.0, 8.0, 500.0)
    lat, lon, alt = global_position(origin, [111_319.49, 0.0, -10.0])  # ~1 degree north, 10 m up
    assert lat == pytest.approx(48e7, abs=2e3) and lon == 8e7 and alt == 510_000
    lat, lon, alt = global_position(origin, [1e12, -1e12, 1e12] + [0.0] * 9)  # a vehicle far out of range
    assert -90e7 <= lat <= 90e7 and -180e7 <= lon <= 180e7 and abs(alt) <= 2e9
    assert math.isfinite(lat)


# -- the dispatch table ----------------------------------------------------------------------------------
def test_each_service_message_goes_to_exactly_one_service_and_a_message_for_another_vehicle_to_none():
    from fakes import FakeBus

    from autopilot import process

    pilot = process.Autopilot(scenario_core.parse_file("hover"), FakeBus())
    handled = [name for service in pilot.services for name in service.handles]
    assert len(handled) == len(set(handled)) and set(pilot.dispatch) == set(process.SERVICE_NAMES)
    pilot.on_input(received(MAV.param_request_read_encode(7, 1, b"H12", -1)))  # system 7: not us
    assert pilot.bus.take() == [] and pilot.input_errors == 0
    pilot.on_input(received(MAV.param_request_read_encode(1, 1, b"H12", -1)))
    assert [m.get_type() for m in pilot.bus.take()] == ["PARAM_VALUE"]
