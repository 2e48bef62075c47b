"""COMMAND_LONG and SET_MODE: arming, modes, mission start and current item, capability and home
requests; every command is answered with a COMMAND_ACK (MAV_RESULT).

Sans-IO: :meth:`CommandService.handle` decodes a message and applies it through ``vehicle``, the
process's mode logic (``arm(bool)``, ``set_mode(mode) -> MAV_RESULT``, ``start_mission(first) ->
MAV_RESULT``, ``set_mission_current(seq) -> bool``, ``request_home()``), and returns the replies
and whether the HEARTBEAT should go out now (the mode or the armed state may have changed).
"""

from __future__ import annotations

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
)

from .events import Reply, reply

FLIGHT_SW_VERSION = 0x00010000  # 0.1.0 as AUTOPILOT_VERSION packs it (major << 24 | minor << 16 | patch << 8)


def autopilot_version() -> Reply:
    return reply("AUTOPILOT_VERSION", CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0)


class CommandService:
    def __init__(self, vehicle):
        self.vehicle = vehicle

    @staticmethod
    def _ack(msg, result: int) -> Reply:
        return reply("COMMAND_ACK", msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())

    def handle(self, msg) -> tuple[list[Reply], bool]:
        """(replies, heartbeat now) for a COMMAND_LONG or SET_MODE addressed to us."""
        v = self.vehicle
        if msg.get_type() == "SET_MODE":
            if msg.base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                v.set_mode(int(msg.custom_mode))
                return [], True
            return [], False
        cmd = msg.command
        if cmd == CMD_ARM_DISARM:
            v.arm(msg.param1 > 0.5)
            return [self._ack(msg, MAV_RESULT_ACCEPTED)], True
        if cmd == CMD_DO_SET_MODE:
            ok = int(msg.param1) & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            return [self._ack(msg, v.set_mode(int(msg.param2)) if ok else MAV_RESULT_UNSUPPORTED)], True
        if cmd == CMD_REQUEST_CAPABILITIES or (cmd == CMD_REQUEST_MESSAGE and int(msg.param1) == MSG_AUTOPILOT_VERSION):
            return [self._ack(msg, MAV_RESULT_ACCEPTED), autopilot_version()], False
        if cmd == CMD_GET_HOME_POSITION or (
            cmd == CMD_REQUEST_MESSAGE and int(msg.param1) in (MSG_HOME_POSITION, MSG_GPS_GLOBAL_ORIGIN)
        ):
            v.request_home()
            return [self._ack(msg, MAV_RESULT_ACCEPTED)], False
        if cmd == CMD_MISSION_START:
            return [self._ack(msg, v.start_mission(int(msg.param1)))], True
        if cmd == CMD_DO_SET_MISSION_CURRENT:
            ok = v.set_mission_current(int(msg.param1))
            return [self._ack(msg, MAV_RESULT_ACCEPTED if ok else MAV_RESULT_DENIED)], False
        return [self._ack(msg, MAV_RESULT_UNSUPPORTED)], False
