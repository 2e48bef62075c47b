"""The protocol constants agree with the dialect's XML, and the signal rows survive the wire codec."""

import xml.etree.ElementTree as ET

import pytest

from helisitl.core.signals import parse
from helisitl.protocol import codec, constants, dialect


def xml_values() -> dict[str, int]:
    """Every enum entry and message id of the dialect, read from the XML files themselves."""
    values = {}
    for name in ("heli.xml", "common.xml", "standard.xml", "minimal.xml"):
        root = ET.parse(dialect.xml_path().parent / name).getroot()
        for entry in root.iter("entry"):
            if entry.get("value") is not None:
                values[entry.get("name")] = int(entry.get("value"), 0)
        for message in root.iter("message"):
            values[f"MAVLINK_MSG_ID_{message.get('name')}"] = int(message.get("id"))
    return values


def test_every_constant_taken_from_the_dialect_has_its_xml_value():
    xml = xml_values()
    assert len(constants.TAKEN) > 60
    wrong = {name: (value, xml.get(name)) for name, value in constants.TAKEN.items() if xml.get(name) != value}
    assert wrong == {}


def test_the_named_constants_are_the_dialect_entries_they_stand_for():
    xml = xml_values()
    expected = {
        "CMD_DO_SET_MODE": "MAV_CMD_DO_SET_MODE", "CMD_ARM_DISARM": "MAV_CMD_COMPONENT_ARM_DISARM",
        "CMD_REQUEST_MESSAGE": "MAV_CMD_REQUEST_MESSAGE", "CMD_MISSION_START": "MAV_CMD_MISSION_START",
        "CMD_REQUEST_CAPABILITIES": "MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES",
        "CMD_DO_SET_MISSION_CURRENT": "MAV_CMD_DO_SET_MISSION_CURRENT",
        "CMD_GET_HOME_POSITION": "MAV_CMD_GET_HOME_POSITION", "NAV_WAYPOINT": "MAV_CMD_NAV_WAYPOINT",
        "NAV_LOITER_TIME": "MAV_CMD_NAV_LOITER_TIME", "NAV_LAND": "MAV_CMD_NAV_LAND",
        "DO_CHANGE_SPEED": "MAV_CMD_DO_CHANGE_SPEED", "FRAME_LOCAL_NED": "MAV_FRAME_LOCAL_NED",
        "FRAME_GLOBAL_RELATIVE_ALT_INT": "MAV_FRAME_GLOBAL_RELATIVE_ALT_INT",
        "MAV_FRAME_BODY_FRD": "MAV_FRAME_BODY_FRD",
        "MISSION_TYPE_ALL": "MAV_MISSION_TYPE_ALL", "MISSION_ACCEPTED": "MAV_MISSION_ACCEPTED",
        "HIL_LOCKSTEP_FLAG": "HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP", "GCS_COMPID": "MAV_COMP_ID_MISSIONPLANNER",
        "AUTOPILOT_COMPID": "MAV_COMP_ID_AUTOPILOT1", "SEVERITY_CRITICAL": "MAV_SEVERITY_CRITICAL",
        "MSG_AUTOPILOT_VERSION": "MAVLINK_MSG_ID_AUTOPILOT_VERSION", "HELI_RESULT_DENIED": "HELI_RESULT_DENIED",
    }  # fmt: skip
    assert {k: getattr(constants, k) for k in expected} == {k: xml[v] for k, v in expected.items()}
    # the axis names index HELI_AXIS, the result names HELI_RESULT
    assert [xml[f"HELI_AXIS_{n.upper()}"] for n in constants.AXIS_NAMES] == list(range(6))
    assert len(constants.HELI_RESULT_NAMES) == 1 + max(v for k, v in xml.items() if k.startswith("HELI_RESULT_"))
    names = ("MAVLINK2", "MISSION_INT", "MISSION_FLOAT", "COMMAND_INT", "PARAM_ENCODE_BYTEWISE")
    capabilities = [xml[f"MAV_PROTOCOL_CAPABILITY_{n}"] for n in names]
    assert constants.CAPABILITIES == sum(capabilities) and len(set(capabilities)) == 5
    assert not constants.CAPABILITIES & xml["MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST"]  # one encoding only


def test_our_own_numbers_do_not_collide():
    assert sorted(constants.MODE_NAMES) == [0, 1, 2, 3] and constants.MODES["mission"] == constants.MISSION
    assert constants.SIM_COMPID not in (constants.AUTOPILOT_COMPID, constants.GCS_COMPID)
    assert constants.AXIS_ALL not in range(len(constants.AXIS_NAMES))


def test_a_signal_row_survives_the_wire_fields():
    row = parse("3 + 0.6*cos(0.02*t) - 1*sin(0.2*t)").row()
    c, n, a, w, p = codec.fields_from_row(row)
    assert n == 2 and len(a) == len(w) == len(p) == 3
    assert list(codec.row_from_fields(c, n, a, w, p)) == list(row)


def test_the_per_step_messages_round_trip_bit_for_bit():
    import numpy as np

    mav = dialect.new_mav(1, 220)
    fields = np.float32(np.linspace(-3.3, 7.7, 13)).astype(np.float64)
    back = np.empty(13)
    codec.odometry_fields(mav.decode(bytearray(codec.odometry(4_000, fields).pack(mav))), back)
    assert back.tobytes() == fields.tobytes()
    controls = np.zeros(16)
    controls[:4] = (0.5, -0.25, 0.125, 1.0)
    msg = mav.decode(bytearray(codec.actuator_controls(4_000, controls, armed=True).pack(mav)))
    assert list(codec.command_controls(msg)) == [0.5, -0.25, 0.125, 1.0] and msg.time_usec == 4_000
    assert msg.mode & constants.MAV_MODE_FLAG_SAFETY_ARMED and msg.flags == constants.HIL_LOCKSTEP_FLAG
    vectors = np.arange(3.0 * codec.CTRL_POS_VECTORS)
    pos = mav.decode(bytearray(codec.ctrl_pos(4_000, vectors, 9.5).pack(mav)))
    values = [v for name in pos.fieldnames if name not in ("time_usec", "thrust") for v in getattr(pos, name)]
    assert values == list(vectors) and pos.thrust == 9.5


def test_the_hot_path_packers_send_the_codec_layouts_byte_for_byte_as_pymavlink_would():
    """heli-sim and heli-autopilot pack the per-frame messages from the codec's wire-order values
    with FastPacker, the log writer packs the codec's message objects: the same frames, and the
    value reader gives back what was packed (the in-process = multi-process contract)."""
    import numpy as np

    from helisitl.protocol.frames import FastPacker, FastReader, FrameEncoder, LinkCounters

    v = np.float32(np.random.default_rng(3).standard_normal(45)).astype(np.float64)
    controls = np.r_[v[:4], np.zeros(12)]
    cases = {
        "ODOMETRY": (codec.odometry_values(2_000, v[:13]), codec.odometry(2_000, v[:13])),
        "HIL_ACTUATOR_CONTROLS": (codec.actuator_controls_values(2_000, controls, True),
                                  codec.actuator_controls(2_000, controls, True)),
        "HELI_CTRL_POS": (codec.ctrl_pos_values(2_000, v[:42], v[44]), codec.ctrl_pos(2_000, v[:42], v[44])),
        "HELI_CTRL_ATT": (codec.ctrl_att_values(2_000, v), codec.ctrl_att(2_000, v)),
        "HELI_SIM_TRUTH": (codec.sim_truth_values(2_000, v[:12]), codec.sim_truth(2_000, v[:12])),
    }  # fmt: skip
    for name, (values, msg) in cases.items():
        fast = FastPacker(FrameEncoder(1, constants.SIM_COMPID), name).pack(values)
        assert fast == FrameEncoder(1, constants.SIM_COMPID).pack(msg), name
        assert repr(FastReader(name, LinkCounters()).read(fast)) == repr(tuple(values)), name  # NaN covariance
    state = FastReader("ODOMETRY", LinkCounters()).read(FastPacker(FrameEncoder(1, 1), "ODOMETRY").pack(
        cases["ODOMETRY"][0]))  # fmt: skip
    assert state[codec.ODOMETRY_STAMP] == 2_000 and list(state[codec.ODOMETRY_STATE]) == list(v[:13])


def test_a_user_controllers_signals_travel_in_one_heli_ctrl_user_with_their_names():
    mav = dialect.new_mav(1, 1)
    names = codec.ctrl_user_names(["e_x", "phi_d"])
    msg = mav.decode(bytearray(codec.ctrl_user(4_000, [1.5, -2.0], names).pack(mav)))
    assert msg.time_usec == 4_000 and codec.ctrl_user_signals(msg) == {"e_x": 1.5, "phi_d": -2.0}
    widest = [f"s{k:09d}" for k in range(codec.CTRL_USER_VALUES)]  # 16 names of 10 characters fit
    frame = codec.ctrl_user(0, range(16), codec.ctrl_user_names(widest)).pack(mav)
    assert codec.ctrl_user_signals(mav.decode(bytearray(frame))) == dict(zip(widest, range(16), strict=True))
    for bad in (["a,b"], [""], ["x"] * 17, ["\u00e9"]):
        with pytest.raises(ValueError, match="HELI_CTRL_USER"):
            codec.ctrl_user_names(bad)


def test_the_streams_packed_from_their_fields_are_the_frames_pymavlink_encodes():
    """The autopilot's 4-20 Hz streams go through FastPacker.pack_fields (the fields of a Reply): byte for byte
    what the encoder makes of the pymavlink message, an integer out of range clamped (and reported) alike."""
    import numpy as np

    from autopilot.process import PACKED_STREAMS
    from autopilot.services.telemetry import Telemetry
    from helisitl.protocol.frames import FrameEncoder

    m = np.array([1.5, -2.25, -30.0, 3.0, -4.0, 0.5, 0.1, -0.2, 2.9, 0.01, 0.02, -0.03])  # the state's floats
    controls = np.array([0.6, 0.0, 0.0, 0.0])
    streams = {name: Telemetry().message(name, 1_234_000, m, controls, None) for name in PACKED_STREAMS}
    fast, slow = FrameEncoder(1, constants.AUTOPILOT_COMPID), FrameEncoder(1, constants.AUTOPILOT_COMPID)
    for name, r in streams.items():
        frame = fast.packer(name).pack_fields(r.fields)
        assert frame == slow.pack(getattr(slow.mav, name.lower() + "_encode")(**r.fields)), name
    fitted = dict(streams["GLOBAL_POSITION_INT"].fields, vx=10**6)  # beyond int16: clamped, not raised
    assert fast.packer("GLOBAL_POSITION_INT").pack_fields(fitted) == slow.pack(slow.mav.global_position_int_encode(
        **fitted))  # fmt: skip
