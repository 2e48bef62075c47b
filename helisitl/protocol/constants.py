"""Every MAVLink number the processes and the ground station use, in one place.

Values the dialect defines (common.xml and heli.xml: MAV_CMD_*, MAV_RESULT, MAV_FRAME, MAV_MISSION_RESULT,
HELI_AXIS, HELI_RESULT, ...) are taken from the generated dialect by name, never typed: a value that
is not in the dialect fails here at import, and tests/test_protocol.py checks every taken value
against the XML itself. What is ours alone (the custom modes, component ids, the axis-all code of
HELI_BOUNDARY_REQUEST, the processes' exit codes and periods) is typed here and nowhere else.
"""

from __future__ import annotations

import numpy as np

from . import dialect

_mav = dialect.load()
TAKEN: dict[str, int] = {}  # dialect name -> value, for the test against the XML


def _take(name: str) -> int:
    value = int(getattr(_mav, name))
    TAKEN[name] = value
    return value


def _enum_names(enum: str, prefix: str, strip: bool = False) -> dict[int, str]:
    """value -> entry name of a dialect enum (without ENUM_END; ``strip`` drops ``prefix``)."""
    out = {}
    for value, entry in _mav.enums[enum].items():
        if entry.name.endswith("_ENUM_END"):
            continue
        _take(entry.name)
        out[value] = entry.name[len(prefix) :] if strip else entry.name
    return out


# -- custom modes of heli-autopilot (HEARTBEAT.custom_mode; ours, not the dialect's) ----------------
STANDBY, TRAJECTORY, HOLD, MISSION = 0, 1, 2, 3  # MISSION = ArduCopter's AUTO, so MAVProxy's "mode AUTO" works
MODE_NAMES = {STANDBY: "standby", TRAJECTORY: "trajectory", HOLD: "hold", MISSION: "mission"}
MODES = {name: number for number, name in MODE_NAMES.items()}

# -- the processes' exit codes and periods (ours: every process that reads them imports them from here) -----
EXIT_OK, EXIT_REFUSED, EXIT_USAGE, EXIT_TIMEOUT = 0, 1, 2, 3  # heli-gcs and heli-log (usage: argparse's own 2)
EXIT_LOST = 4  # heli-sim's exit status when the vehicle is lost (the run's log is still complete up to then)
EXIT_LOG_WRITE = 5  # heli-log record's exit status when its file cannot be written (a full or failing disk)
SYSTEM_TIME_PERIOD_US = 20_000  # the simulator's SYSTEM_TIME, the run's clock: 50 Hz of simulated time
HEARTBEAT_PERIOD_US = 1_000_000  # the simulator's HEARTBEAT: 1 Hz of simulated time
ATTITUDE_PERIOD_US = 50_000  # the autopilot's ATTITUDE telemetry (20 Hz), which the in-process log mirrors

# -- the wire's value range ---------------------------------------------------------------------------
# a MAVLink ``float`` is IEEE float32 (the dialect names the type, not its range)
FLOAT32_MAX = float(np.finfo(np.float32).max)

# -- system and component ids ------------------------------------------------------------------------
AUTOPILOT_COMPID = _take("MAV_COMP_ID_AUTOPILOT1")
SIM_COMPID = 220  # the simulator: a component of its own (its HEARTBEAT says MAV_AUTOPILOT_INVALID)
GCS_SYSID = 255  # the ground-station convention (QGroundControl, MAVProxy)
GCS_COMPID = _take("MAV_COMP_ID_MISSIONPLANNER")

# -- HEARTBEAT -----------------------------------------------------------------------------------------
MAV_TYPE_GENERIC = _take("MAV_TYPE_GENERIC")
MAV_TYPE_HELICOPTER = _take("MAV_TYPE_HELICOPTER")
MAV_TYPE_GCS = _take("MAV_TYPE_GCS")
MAV_AUTOPILOT_GENERIC = _take("MAV_AUTOPILOT_GENERIC")
MAV_AUTOPILOT_INVALID = _take("MAV_AUTOPILOT_INVALID")
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = _take("MAV_MODE_FLAG_CUSTOM_MODE_ENABLED")
MAV_MODE_FLAG_SAFETY_ARMED = _take("MAV_MODE_FLAG_SAFETY_ARMED")
MAV_STATE_STANDBY = _take("MAV_STATE_STANDBY")
MAV_STATE_ACTIVE = _take("MAV_STATE_ACTIVE")
MAV_STATE_CRITICAL = _take("MAV_STATE_CRITICAL")
MAV_LANDED_STATE_ON_GROUND = _take("MAV_LANDED_STATE_ON_GROUND")
MAV_LANDED_STATE_IN_AIR = _take("MAV_LANDED_STATE_IN_AIR")
MAV_VTOL_STATE_UNDEFINED = _take("MAV_VTOL_STATE_UNDEFINED")

# -- commands (COMMAND_LONG / COMMAND_INT) and their results ------------------------------------------
CMD_DO_SET_MODE = _take("MAV_CMD_DO_SET_MODE")
CMD_ARM_DISARM = _take("MAV_CMD_COMPONENT_ARM_DISARM")
CMD_REQUEST_MESSAGE = _take("MAV_CMD_REQUEST_MESSAGE")
CMD_REQUEST_CAPABILITIES = _take("MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES")
CMD_MISSION_START = _take("MAV_CMD_MISSION_START")
CMD_DO_SET_MISSION_CURRENT = _take("MAV_CMD_DO_SET_MISSION_CURRENT")
CMD_GET_HOME_POSITION = _take("MAV_CMD_GET_HOME_POSITION")
CMD_SET_MESSAGE_INTERVAL = _take("MAV_CMD_SET_MESSAGE_INTERVAL")
CMD_GET_MESSAGE_INTERVAL = _take("MAV_CMD_GET_MESSAGE_INTERVAL")
# MAV_CMD_COMPONENT_ARM_DISARM param2 that forces arming past the checks or disarming in flight: common.xml
# gives it only in the param's text and limits ("21196: force arming/disarming"), no enum carries it
ARM_FORCE_MAGIC = 21196
MAV_RESULT_ACCEPTED = _take("MAV_RESULT_ACCEPTED")
MAV_RESULT_TEMPORARILY_REJECTED = _take("MAV_RESULT_TEMPORARILY_REJECTED")
MAV_RESULT_DENIED = _take("MAV_RESULT_DENIED")
MAV_RESULT_UNSUPPORTED = _take("MAV_RESULT_UNSUPPORTED")
MAV_RESULT_FAILED = _take("MAV_RESULT_FAILED")
# MAV_RESULT as a ground station prints it ("temporarily rejected", ...)
MAV_RESULT_NAMES = {v: n.lower().replace("_", " ") for v, n in _enum_names("MAV_RESULT", "MAV_RESULT_", True).items()
                    if v <= _take("MAV_RESULT_IN_PROGRESS")}  # fmt: skip
MAV_RESULT_NAMES.setdefault(6, "cancelled")  # MAV_RESULT_CANCELLED of newer common.xml versions

# -- messages asked for with MAV_CMD_REQUEST_MESSAGE, capabilities, severities, flags --------------------
MSG_AUTOPILOT_VERSION = _take("MAVLINK_MSG_ID_AUTOPILOT_VERSION")
MSG_HOME_POSITION = _take("MAVLINK_MSG_ID_HOME_POSITION")
MSG_GPS_GLOBAL_ORIGIN = _take("MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN")
MSG_SET_MODE = _take("MAVLINK_MSG_ID_SET_MODE")  # COMMAND_ACK.command answering SET_MODE (as ArduPilot does)
MSG_MESSAGE_INTERVAL = _take("MAVLINK_MSG_ID_MESSAGE_INTERVAL")
MSG_HEARTBEAT = _take("MAVLINK_MSG_ID_HEARTBEAT")
# AUTOPILOT_VERSION.capabilities: what this vehicle does. MISSION_FLOAT: it takes MISSION_ITEM and answers
# MISSION_REQUEST too; PARAM_ENCODE_BYTEWISE: integer parameters travel bytewise in PARAM_VALUE's float (what
# MAVSDK reads from any autopilot but ArduPilot). Not PARAM_FLOAT: deprecated, it stands for C-cast encoding.
CAPABILITIES = 0
for _name in ("MAVLINK2", "MISSION_INT", "MISSION_FLOAT", "COMMAND_INT", "PARAM_ENCODE_BYTEWISE"):
    CAPABILITIES |= _take(f"MAV_PROTOCOL_CAPABILITY_{_name}")
SEVERITY_CRITICAL = _take("MAV_SEVERITY_CRITICAL")
SEVERITY_WARNING = _take("MAV_SEVERITY_WARNING")
SEVERITY_INFO = _take("MAV_SEVERITY_INFO")
_STATUSTEXT = _mav.MAVLink_statustext_message
STATUSTEXT_LEN = _STATUSTEXT.array_lengths[_STATUSTEXT.ordered_fieldnames.index("text")]  # text bytes per chunk
HIL_LOCKSTEP_FLAG = _take("HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP")
MAV_PARAM_TYPE_REAL32 = _take("MAV_PARAM_TYPE_REAL32")
MAV_PARAM_TYPE_INT32 = _take("MAV_PARAM_TYPE_INT32")
MAV_PARAM_ERROR_DOES_NOT_EXIST = _take("MAV_PARAM_ERROR_DOES_NOT_EXIST")

# -- frames ----------------------------------------------------------------------------------------------
MAV_FRAME_LOCAL_NED = _take("MAV_FRAME_LOCAL_NED")
MAV_FRAME_BODY_FRD = _take("MAV_FRAME_BODY_FRD")
FRAME_GLOBAL = _take("MAV_FRAME_GLOBAL")
FRAME_LOCAL_NED = MAV_FRAME_LOCAL_NED
FRAME_MISSION = _take("MAV_FRAME_MISSION")
FRAME_GLOBAL_RELATIVE_ALT = _take("MAV_FRAME_GLOBAL_RELATIVE_ALT")
FRAME_GLOBAL_INT = _take("MAV_FRAME_GLOBAL_INT")
FRAME_GLOBAL_RELATIVE_ALT_INT = _take("MAV_FRAME_GLOBAL_RELATIVE_ALT_INT")
# the frames whose x/y are latitude/longitude (degE7 in the _INT forms, scaled by GLOBAL_SCALE on the wire)
GLOBAL_FRAMES = (FRAME_GLOBAL, FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_INT, FRAME_GLOBAL_RELATIVE_ALT_INT)
FRAME_NAMES = {v: n for v, n in _enum_names("MAV_FRAME", "MAV_FRAME_", True).items()
               if v in (FRAME_GLOBAL, FRAME_LOCAL_NED, FRAME_MISSION, FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_INT,
                        FRAME_GLOBAL_RELATIVE_ALT_INT)}  # fmt: skip

# -- missions ----------------------------------------------------------------------------------------------
NAV_WAYPOINT = _take("MAV_CMD_NAV_WAYPOINT")
NAV_LOITER_TIME = _take("MAV_CMD_NAV_LOITER_TIME")
NAV_LAND = _take("MAV_CMD_NAV_LAND")
DO_CHANGE_SPEED = _take("MAV_CMD_DO_CHANGE_SPEED")
MISSION_TYPE_MISSION = _take("MAV_MISSION_TYPE_MISSION")
MISSION_TYPE_FENCE = _take("MAV_MISSION_TYPE_FENCE")
MISSION_TYPE_RALLY = _take("MAV_MISSION_TYPE_RALLY")
MISSION_TYPE_ALL = _take("MAV_MISSION_TYPE_ALL")
MISSION_RESULT_NAMES = _enum_names("MAV_MISSION_RESULT", "")  # value -> "MAV_MISSION_ACCEPTED", ...
MISSION_ACCEPTED = _take("MAV_MISSION_ACCEPTED")
# MISSION_ITEM_INT local-frame x/y: metres x 1e4 by the spec, x 1e7 by MAVProxy and QGC (ARCHITECTURE.md, Dependencies)
LOCAL_SCALE_SPEC, LOCAL_SCALE_MAVPROXY = 1e4, 1e7
GLOBAL_SCALE = 1e7  # degrees x 1e7 in the global frames
MISSION_STATE_NO_MISSION = _take("MISSION_STATE_NO_MISSION")
MISSION_STATE_NOT_STARTED = _take("MISSION_STATE_NOT_STARTED")
MISSION_STATE_ACTIVE = _take("MISSION_STATE_ACTIVE")
MISSION_STATE_PAUSED = _take("MISSION_STATE_PAUSED")
MISSION_STATE_COMPLETE = _take("MISSION_STATE_COMPLETE")
# MISSION_CURRENT fields common.xml defines in their text, not by an enum: total with no mission on the
# vehicle (its invalid value UINT16_MAX), mission_mode 1 in a mission mode, 2 suspended (not in one)
MISSION_TOTAL_NONE = 0xFFFF
MISSION_MODE_ACTIVE, MISSION_MODE_SUSPENDED = 1, 2

# -- heli.xml: axes and results of HELI_TRAJECTORY / HELI_BOUNDARY ------------------------------------------
AXIS_X = _take("HELI_AXIS_X")
AXIS_Y = _take("HELI_AXIS_Y")
AXIS_Z = _take("HELI_AXIS_Z")
AXIS_PHI = _take("HELI_AXIS_PHI")
AXIS_THETA = _take("HELI_AXIS_THETA")
AXIS_PSI = _take("HELI_AXIS_PSI")
AXIS_NAMES = ("X", "Y", "Z", "phi", "theta", "psi")  # index = HELI_AXIS value (the scenario files' names)
ANGLE_AXES = (AXIS_PHI, AXIS_THETA, AXIS_PSI)
TRAJECTORY_AXES = (AXIS_X, AXIS_Y, AXIS_Z, AXIS_PSI)  # the axes HELI_TRAJECTORY sets
AXIS_ALL = 255  # HELI_BOUNDARY_REQUEST.axis: every axis (heli.xml's field description)
HELI_RESULT_ACCEPTED = _take("HELI_RESULT_ACCEPTED")
HELI_RESULT_NOT_FINITE = _take("HELI_RESULT_NOT_FINITE")
HELI_RESULT_INVERTED = _take("HELI_RESULT_INVERTED")
HELI_RESULT_NO_MARGIN = _take("HELI_RESULT_NO_MARGIN")
HELI_RESULT_IN_PAST = _take("HELI_RESULT_IN_PAST")
HELI_RESULT_BAD_AXIS = _take("HELI_RESULT_BAD_AXIS")
HELI_RESULT_TOO_MANY_TERMS = _take("HELI_RESULT_TOO_MANY_TERMS")
HELI_RESULT_DENIED = _take("HELI_RESULT_DENIED")
# HELI_RESULT as printed: "no room for the SPA margin" says more than NO_MARGIN
HELI_RESULT_NAMES = ("accepted", "not finite", "lower not below upper", "no room for the SPA margin",
                     "activation in the past", "bad axis", "too many terms", "denied")  # fmt: skip
