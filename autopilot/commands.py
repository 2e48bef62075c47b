"""COMMAND_LONG, COMMAND_INT and SET_MODE: arming, modes, mission start and current item, capability
and home requests; every command is answered with a COMMAND_ACK (MAV_RESULT), SET_MODE too (with
``command`` = SET_MODE's message id, as ArduPilot does).

Sans-IO: :meth:`CommandService.handle` decodes a message and applies it through ``vehicle``, the
process's mode logic (``arm(bool)``, ``set_mode(mode) -> MAV_RESULT``, ``start_mission(first) ->
MAV_RESULT``, ``set_mission_current(seq) -> bool``, ``request_home()``), and returns the replies
and whether the HEARTBEAT should go out now (the mode or the armed state may have changed).

A command we handle with a parameter that is not finite (any of the seven), or with a non-whole
number where an id, a mode or an item index is meant, is refused with MAV_RESULT_DENIED (the
command protocol's "supported, but a parameter value is invalid") and changes nothing (issue 12).
ARM takes exactly 0 (disarm) or 1 (arm), as common.xml says; anything else is DENIED too.
"""

from __future__ import annotations

import math

from helisitl.protocol.constants import (
    CAPABILITIES,
    CMD_ARM_DISARM,
    CMD_DO_SET_MISSION_CURRENT,
    CMD_DO_SET_MODE,
    CMD_GET_HOME_POSITION,
    CMD_MISSION_START,
    CMD_REQUEST_CAPABILITIES,
    CMD_REQUEST_MESSAGE,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_UNSUPPORTED,
    MSG_AUTOPILOT_VERSION,
    MSG_GPS_GLOBAL_ORIGIN,
    MSG_HOME_POSITION,
    MSG_SET_MODE,
)

from .events import Reply, reply

FLIGHT_SW_VERSION = 0x00010000  # 0.1.0 as AUTOPILOT_VERSION packs it (major << 24 | minor << 16 | patch << 8)
HANDLED = (CMD_ARM_DISARM, CMD_DO_SET_MODE, CMD_REQUEST_CAPABILITIES, CMD_REQUEST_MESSAGE, CMD_GET_HOME_POSITION,
           CMD_MISSION_START, CMD_DO_SET_MISSION_CURRENT)  # fmt: skip


def autopilot_version() -> Reply:
    return reply("AUTOPILOT_VERSION", CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0)


def command_params(msg) -> tuple[float, ...]:
    """The seven parameters of a COMMAND_LONG, or of a COMMAND_INT (whose 5 and 6 are the integers x, y)."""
    if msg.get_type() == "COMMAND_INT":
        return (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
    return (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)


def whole(value: float) -> int | None:
    """A parameter meant as a whole number (a message id, a mode, an item index); None if it is not one."""
    if not math.isfinite(value) or value != math.floor(value):
        return None
    return int(value)


class CommandService:
    def __init__(self, vehicle):
        self.vehicle = vehicle

    @staticmethod
    def _ack(msg, result: int, command: int | None = None) -> Reply:
        command = msg.command if command is None else command
        return reply("COMMAND_ACK", command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())

    def handle(self, msg) -> tuple[list[Reply], bool]:
        """(replies, heartbeat now) for a COMMAND_LONG, COMMAND_INT or SET_MODE addressed to us."""
        if msg.get_type() == "SET_MODE":
            if not msg.base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return [self._ack(msg, MAV_RESULT_UNSUPPORTED, MSG_SET_MODE)], False
            # custom_mode is a uint32 on the wire: always a whole number
            return [self._ack(msg, self.vehicle.set_mode(int(msg.custom_mode)), MSG_SET_MODE)], True
        if msg.command not in HANDLED:
            return [self._ack(msg, MAV_RESULT_UNSUPPORTED)], False
        params = command_params(msg)
        if not all(math.isfinite(p) for p in params):
            return [self._ack(msg, MAV_RESULT_DENIED)], False
        return self._apply(msg, msg.command, params)

    def _apply(self, msg, cmd: int, params) -> tuple[list[Reply], bool]:
        v, first = self.vehicle, whole(params[0])
        if cmd == CMD_ARM_DISARM:
            if first not in (0, 1):
                return [self._ack(msg, MAV_RESULT_DENIED)], False
            v.arm(first == 1)
            return [self._ack(msg, MAV_RESULT_ACCEPTED)], True
        if cmd == CMD_DO_SET_MODE:
            mode = whole(params[1])
            if first is None or mode is None:
                return [self._ack(msg, MAV_RESULT_DENIED)], False
            if not first & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return [self._ack(msg, MAV_RESULT_UNSUPPORTED)], True
            return [self._ack(msg, v.set_mode(mode))], True
        if cmd == CMD_REQUEST_CAPABILITIES:
            return [self._ack(msg, MAV_RESULT_ACCEPTED), autopilot_version()], False
        if cmd == CMD_GET_HOME_POSITION:
            v.request_home()
            return [self._ack(msg, MAV_RESULT_ACCEPTED)], False
        if first is None:  # REQUEST_MESSAGE's message id, MISSION_START's first item, the current item
            return [self._ack(msg, MAV_RESULT_DENIED)], False
        if cmd == CMD_REQUEST_MESSAGE:
            if first == MSG_AUTOPILOT_VERSION:
                return [self._ack(msg, MAV_RESULT_ACCEPTED), autopilot_version()], False
            if first in (MSG_HOME_POSITION, MSG_GPS_GLOBAL_ORIGIN):
                v.request_home()
                return [self._ack(msg, MAV_RESULT_ACCEPTED)], False
            return [self._ack(msg, MAV_RESULT_UNSUPPORTED)], False
        if cmd == CMD_MISSION_START:
            return [self._ack(msg, v.start_mission(first))], True
        ok = v.set_mission_current(first)  # CMD_DO_SET_MISSION_CURRENT
        return [self._ack(msg, MAV_RESULT_ACCEPTED if ok else MAV_RESULT_DENIED)], False
