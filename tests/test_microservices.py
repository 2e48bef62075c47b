"""The vehicle's MAVLink microservices through the autopilot process's handlers, on a fake bus (no
processes): arming rules, REQUEST_MESSAGE and message intervals, parameters and SYSID_MYGCS, TIMESYNC."""

import math

import numpy as np
import pytest
from fakes import MAV, FakeBus, acks, command, hover_fields, received, texts

from autopilot import process as ap_mod
from autopilot.services.arming import Readiness, refusal
from autopilot.services.events import reply
from autopilot.services.parameter_protocol import ORDER, TYPES, ParameterService, decode, encode
from autopilot.services.telemetry import STATE_MESSAGES, STREAM_US, Telemetry
from helisitl.protocol import constants as c
from helisitl.protocol import dialect

NAN = math.nan
IDS = {name: cls.id for name, cls in dialect.message_classes().items()}


def fly(pilot, hover, steps=1, start_us=0):
    """``steps`` states of the hover's initial state, one control period apart."""
    fields = hover_fields(hover)
    for k in range(steps):
        pilot.on_state_values(start_us + k * pilot.ctrl_period_us, fields)


def mavsdk_arm(arm: bool, force: float = NAN):
    return command(c.CMD_ARM_DISARM, 1.0 if arm else 0.0, force, *[NAN] * 5)


# -- arming ---------------------------------------------------------------------------------------------
# the arming and mode rules on their own: tests/test_modes.py; here, that the process feeds them what it sees
def test_arming_is_refused_while_the_state_is_lost_or_not_finite_unless_forced(pilot, hover):
    """The process's readiness (the state-loss failsafe, the telemetry's finite check) reaches the machine."""
    bus = pilot.bus
    fly(pilot, hover, 1)
    pilot.on_clock(received(MAV.system_time_encode(10_000_000, 0), src=(1, c.SIM_COMPID)))  # 10 s, no state
    assert pilot.state_lost
    bus.take()
    pilot.on_input(mavsdk_arm(True))
    assert acks(bus) == [(c.CMD_ARM_DISARM, c.MAV_RESULT_TEMPORARILY_REJECTED)] and not pilot.armed
    assert any("arming refused: no state" in t for t in texts(bus))
    fields = hover_fields(hover)
    fields[7] = NAN
    pilot.on_state_values(10_004_000, fields)  # a state again, but not finite
    assert not pilot.state_lost and not pilot.telemetry.state_finite
    bus.take()
    pilot.on_input(mavsdk_arm(True))
    assert acks(bus) == [(c.CMD_ARM_DISARM, c.MAV_RESULT_TEMPORARILY_REJECTED)] and not pilot.armed
    assert any("state not finite" in t for t in texts(bus))
    pilot.on_input(mavsdk_arm(True, c.ARM_FORCE_MAGIC))
    assert acks(bus) == [(c.CMD_ARM_DISARM, c.MAV_RESULT_ACCEPTED)] and pilot.armed


def test_the_arming_rules_alone():
    ground, air = Readiness(flying=False), Readiness(flying=True)
    assert refusal(False, False, True, ground) is None
    assert refusal(False, False, True, air)[0] == c.MAV_RESULT_DENIED
    assert refusal(False, True, True, air) is None  # forced
    assert refusal(False, False, False, air) is None  # already disarmed: nothing to refuse
    assert refusal(True, False, False, Readiness(False, ctrl_fault=True))[0] == c.MAV_RESULT_TEMPORARILY_REJECTED
    assert refusal(True, False, True, Readiness(False, state_lost=True)) is None  # already armed


# -- REQUEST_MESSAGE, message intervals --------------------------------------------------------------
@pytest.mark.parametrize("name", [*STREAM_US, "AUTOPILOT_VERSION"])
def test_request_message_is_acked_then_the_message_follows(pilot, hover, name):
    bus = pilot.bus
    fly(pilot, hover, 1)
    bus.take()
    pilot.on_input(command(c.CMD_REQUEST_MESSAGE, IDS[name], *[NAN] * 6))
    if name in STATE_MESSAGES:  # from the next state
        fly(pilot, hover, 1, start_us=pilot.ctrl_period_us)
    sent = [m.get_type() for m in bus.take() if m.get_type() in ("COMMAND_ACK", name)]
    assert sent == ["COMMAND_ACK", name]


def test_gps_global_origin_and_autopilot_version_answer_before_any_state(pilot):
    """MAVSDK asks right after connecting, while the stack waits for the simulator."""
    bus = pilot.bus
    for name in ("AUTOPILOT_VERSION", "GPS_GLOBAL_ORIGIN", "HOME_POSITION"):
        pilot.on_input(command(c.CMD_REQUEST_MESSAGE, IDS[name], *[NAN] * 6))
        assert [m.get_type() for m in bus.take()] == ["COMMAND_ACK", name]
    version = pilot.commands.handle(command(c.CMD_REQUEST_MESSAGE, IDS["AUTOPILOT_VERSION"]))[1].fields
    assert version["uid"] == ap_mod.Autopilot(pilot.sc, FakeBus()).commands.handle(
        command(c.CMD_REQUEST_MESSAGE, IDS["AUTOPILOT_VERSION"]))[1].fields["uid"]  # fmt: skip
    assert version["uid"] != ap_mod.Autopilot(pilot.sc, FakeBus(sysid=2)).commands.handle(
        command(c.CMD_REQUEST_MESSAGE, IDS["AUTOPILOT_VERSION"]))[1].fields["uid"]  # fmt: skip


def count_in(pilot, hover, seconds: float) -> dict:
    bus = pilot.bus
    bus.take()
    start = pilot.last_state_us + pilot.ctrl_period_us
    fly(pilot, hover, int(seconds * 1e6 / pilot.ctrl_period_us), start_us=start)
    counts = {}
    for m in bus.take():
        counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
    return counts


def test_set_message_interval_paces_a_stream_in_simulated_time_and_0_restores_it(pilot, hover):
    bus = pilot.bus
    fly(pilot, hover, 1)
    assert count_in(pilot, hover, 2.0)["ATTITUDE"] == 40  # 20 Hz by default
    pilot.on_input(command(c.CMD_SET_MESSAGE_INTERVAL, IDS["ATTITUDE"], 200_000, *[NAN] * 5))
    assert acks(bus) == [(c.CMD_SET_MESSAGE_INTERVAL, c.MAV_RESULT_ACCEPTED)]
    assert count_in(pilot, hover, 2.0)["ATTITUDE"] == 10
    pilot.on_input(command(c.CMD_GET_MESSAGE_INTERVAL, IDS["ATTITUDE"]))
    assert [(m.message_id, m.interval_us) for m in bus.take("MESSAGE_INTERVAL")] == [(IDS["ATTITUDE"], 200_000)]
    pilot.on_input(command(c.CMD_SET_MESSAGE_INTERVAL, IDS["ATTITUDE"], -1))
    assert "ATTITUDE" not in count_in(pilot, hover, 1.0)
    pilot.on_input(command(c.CMD_SET_MESSAGE_INTERVAL, IDS["ATTITUDE"], 0))
    assert count_in(pilot, hover, 1.0)["ATTITUDE"] == 20


@pytest.mark.parametrize("name, interval, why", [
    ("ATTITUDE", 1000, "shorter than the state period"),  # faster than one per state
    ("HEARTBEAT", -1, "cannot be switched off"),
    ("HEARTBEAT", 5e6, "at least every"),
    ("PARAM_VALUE", 1e6, "not streamed"),
    ("ATTITUDE", -5, "-1 (off), 0 (default)"),
])  # fmt: skip
def test_an_impossible_interval_is_denied_with_its_reason_and_changes_nothing(pilot, name, interval, why):
    bus = pilot.bus
    before = dict(pilot.telemetry.interval_us)
    pilot.on_input(command(c.CMD_SET_MESSAGE_INTERVAL, IDS[name], interval))
    assert acks(bus) == [(c.CMD_SET_MESSAGE_INTERVAL, c.MAV_RESULT_DENIED)]
    assert any(why in t for t in texts(bus)) and pilot.telemetry.interval_us == before


def test_message_interval_says_0_for_a_message_not_streamed(pilot):
    pilot.on_input(command(c.CMD_REQUEST_MESSAGE, c.MSG_MESSAGE_INTERVAL, IDS["PARAM_VALUE"]))
    (reply,) = pilot.bus.take("MESSAGE_INTERVAL")
    assert (reply.message_id, reply.interval_us) == (IDS["PARAM_VALUE"], 0)


def test_a_requested_state_message_goes_out_once_even_when_switched_off():
    tel = Telemetry(min_interval_us=4000)
    assert tel.set_interval("VFR_HUD", -1) is None
    tel.request("VFR_HUD")
    current = reply("MISSION_CURRENT", 0, 0, c.MISSION_STATE_NO_MISSION, 0)
    args = dict(mode=c.HOLD, armed=True, state_lost=False, active=True, mission_current=lambda: current, link=_Link())
    m = np.zeros(12)
    assert [r.name for r in tel.tick(0, m, np.zeros(16), **args)].count("VFR_HUD") == 1
    assert "VFR_HUD" not in [r.name for r in tel.tick(1_000_000, m, np.zeros(16), **args)]


class _Link:
    frames_ok = bad_crc = bad_length = bad_signature = unknown_id = 0


# -- parameters ----------------------------------------------------------------------------------------
def test_integer_parameters_are_declared_with_their_type_and_travel_bytewise():
    assert TYPES["H12"] == c.MAV_PARAM_TYPE_REAL32 and TYPES["USE_SPA"] == c.MAV_PARAM_TYPE_INT32
    assert TYPES["SYSID_MYGCS"] == c.MAV_PARAM_TYPE_INT32 and TYPES["LAW"] == c.MAV_PARAM_TYPE_INT32
    one = encode(1, c.MAV_PARAM_TYPE_INT32)
    assert 0 < one < 1e-44  # the integer 1 in the float's bytes (a denormal), not 1.0
    assert decode(one, c.MAV_PARAM_TYPE_INT32) == 1.0 and decode(1.0, c.MAV_PARAM_TYPE_INT32) == 1.0  # MAVProxy
    assert decode(encode(245, c.MAV_PARAM_TYPE_INT32), c.MAV_PARAM_TYPE_INT32) == 245.0
    assert decode(0.5, c.MAV_PARAM_TYPE_INT32) == 0.5  # neither: left to the checks, which refuse it
    assert decode(1.5, c.MAV_PARAM_TYPE_REAL32) == 1.5


def test_a_switch_is_set_bytewise_as_mavsdk_sends_it_and_c_cast_as_mavproxy_does():
    from autopilot.laws import gains as gains_mod

    svc = ParameterService(gains_mod.from_mapping())
    for raw in (encode(0, c.MAV_PARAM_TYPE_INT32), 1.0):
        (echo,), texts_ = svc.answer(received(MAV.param_set_encode(1, 1, b"USE_SPA", raw, c.MAV_PARAM_TYPE_INT32)))
        assert svc.gains.use_spa is (raw == 1.0) and echo.fields["param_type"] == c.MAV_PARAM_TYPE_INT32
        assert decode(echo.fields["param_value"], c.MAV_PARAM_TYPE_INT32) == float(svc.gains.use_spa)


def test_read_by_name_and_by_index_and_an_unknown_one_gets_param_error(pilot):
    from autopilot.laws import gains as gains_mod

    svc = ParameterService(gains_mod.from_mapping())
    by_name, _ = svc.answer(received(MAV.param_request_read_encode(1, 1, b"H12", -1)))
    index = by_name[0].fields["param_index"]
    by_index, _ = svc.answer(received(MAV.param_request_read_encode(1, 1, b"ignored", index)))
    assert by_name == by_index and ORDER[index] == "H12"
    for name, idx in ((b"NO_SUCH", -1), (b"", len(ORDER)), (b"H12", -2)):
        (err,), _ = svc.answer(received(MAV.param_request_read_encode(1, 1, name, idx)))
        assert err.name == "PARAM_ERROR" and err.fields["error"] == c.MAV_PARAM_ERROR_DOES_NOT_EXIST
        assert (err.fields["target_system"], err.fields["param_index"]) == (c.GCS_SYSID, idx)
    (err,), texts_ = svc.answer(received(MAV.param_set_encode(1, 1, b"NO_SUCH", 1.0, c.MAV_PARAM_TYPE_REAL32)))
    assert err.name == "PARAM_ERROR" and "unknown parameter" in texts_[0].text
    listed, _ = svc.answer(received(MAV.param_request_list_encode(1, 1)))
    assert [r.fields["param_id"].decode() for r in listed] == ORDER
    assert [r.fields["param_index"] for r in listed] == list(range(len(ORDER)))


def test_sysid_mygcs_is_a_parameter_and_setting_it_changes_the_watched_ground_station(pilot):
    gcs_beat = MAV.heartbeat_encode(c.MAV_TYPE_GCS, c.MAV_AUTOPILOT_INVALID, 0, 0, c.MAV_STATE_ACTIVE)
    bus = pilot.bus
    pilot.on_input(received(MAV.param_request_read_encode(1, 1, b"SYSID_MYGCS", -1)))
    (value,) = bus.take("PARAM_VALUE")
    assert decode(value.param_value, value.param_type) == c.GCS_SYSID
    mavsdk = 245
    pilot.on_input(received(MAV.heartbeat_encode(c.MAV_TYPE_GCS, 0, 0, 0, 0), (mavsdk, c.GCS_COMPID)))
    assert pilot.failsafes.gcs_seen_us is None  # not watched yet
    pilot.on_input(received(MAV.param_set_encode(1, 1, b"SYSID_MYGCS", encode(mavsdk, c.MAV_PARAM_TYPE_INT32),
                                                 c.MAV_PARAM_TYPE_INT32)))  # fmt: skip
    (echo,) = bus.take("PARAM_VALUE")
    assert decode(echo.param_value, echo.param_type) == mavsdk and pilot.failsafes.gcs_sysid == mavsdk
    pilot.on_input(received(gcs_beat, (mavsdk, c.GCS_COMPID)))
    assert pilot.failsafes.gcs_seen_us == 0
    for bad in (1.0, 0.0, 256.0, NAN):  # the vehicle's own id, no system id
        pilot.on_input(received(MAV.param_set_encode(1, 1, b"SYSID_MYGCS", bad, c.MAV_PARAM_TYPE_INT32)))
        (echo,) = bus.take("PARAM_VALUE")
        assert decode(echo.param_value, echo.param_type) == mavsdk and pilot.failsafes.gcs_sysid == mavsdk, bad


# -- TIMESYNC ------------------------------------------------------------------------------------------
def test_timesync_request_is_answered_with_simulated_time_in_ns(pilot, hover):
    bus = pilot.bus
    fly(pilot, hover, 3)
    bus.take()
    pilot.on_input(received(MAV.timesync_encode(0, 123_456_789)))
    (answer,) = bus.take("TIMESYNC")
    assert (answer.tc1, answer.ts1) == (pilot.sim_now_us * 1000, 123_456_789) and answer.tc1 > 0
    pilot.on_input(received(MAV.timesync_encode(5, 1)))  # a response: not answered
    assert bus.take("TIMESYNC") == []


# -- MISSION_CURRENT -----------------------------------------------------------------------------------
def test_mission_current_says_no_mission_and_is_emitted_after_any_set_current(pilot):
    bus = pilot.bus
    pilot.on_input(command(c.CMD_REQUEST_MESSAGE, IDS["MISSION_CURRENT"]))
    (current,) = bus.take("MISSION_CURRENT")
    assert (current.total, current.mission_state) == (c.MISSION_TOTAL_NONE, c.MISSION_STATE_NO_MISSION)
    assert current.mission_mode == c.MISSION_MODE_SUSPENDED  # standby: not in a mission mode
    pilot.on_input(received(MAV.mission_set_current_encode(1, 1, 3)))  # no such item: emitted all the same
    (current,) = bus.take("MISSION_CURRENT")
    assert current.seq == 0 and any("no mission item 3" in t for t in texts(bus))


def test_a_ping_request_is_answered_to_the_requester_and_a_response_is_not(pilot):
    bus = pilot.bus
    pilot.on_input(received(MAV.ping_encode(777, 5, 0, 0), (245, c.GCS_COMPID)))
    (answer,) = bus.take("PING")
    assert (answer.time_usec, answer.seq, answer.target_system, answer.target_component) == (777, 5, 245, c.GCS_COMPID)
    pilot.on_input(received(MAV.ping_encode(777, 6, 9, 1)))  # someone's answer
    assert bus.take("PING") == []


def test_a_flood_of_refused_commands_is_answered_each_time_but_said_once(pilot, hover):
    bus = pilot.bus
    pilot.on_input(mavsdk_arm(True))
    pilot.on_input(command(c.CMD_DO_SET_MODE, c.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, c.HOLD))
    fly(pilot, hover, 1)
    bus.take()
    for _ in range(200):
        pilot.on_input(mavsdk_arm(False))
    assert acks(bus) == [(c.CMD_ARM_DISARM, c.MAV_RESULT_DENIED)] * 200 and pilot.armed
    assert [t for t in texts(bus) if "disarm refused" in t] == ["disarm refused: flying (force with param2 = 21196)"]
    assert pilot.refusals_unsaid == 199
