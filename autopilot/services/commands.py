"""The MAVLink command protocol: COMMAND_LONG, COMMAND_INT and SET_MODE, each answered with exactly one
COMMAND_ACK (SET_MODE too, with ``command`` = SET_MODE's message id, as ArduPilot does), followed by the
message a request asks for.

Sans-IO: :meth:`CommandService.handle` decodes a message and applies it through ``helm``
(:class:`autopilot.services.helm.Helm`: ``arm(arm, force)``, ``set_mode(mode)``, ``start_mission(first, last)``,
``set_mission_current(seq, reset)``, each ``-> (MAV_RESULT, effects)``) and ``streams``, the telemetry's
side (``message_now(name) -> [Reply] | None``, ``set_message_interval(name, us) -> why | None``,
``message_interval(name) -> us``). It returns the effects of :mod:`autopilot.services.events` in order:
what the helm said, the ack and the messages that follow it, why an interval cannot be set (a
:class:`Refusal`: the code alone does not say), and :data:`HEARTBEAT_NOW` when the mode or the armed state may
have changed.

Parameters (:data:`COMMANDS`, from common.xml): each command lists the parameters it reads. NaN is MAVLink's
"not used": any value, NaN too, in a parameter a command does not read is ignored. A parameter it reads must
be finite, else MAV_RESULT_DENIED ("supported, but a parameter value is invalid") and nothing changes, except
where the parameter has a default that NaN stands for (ARM's force: not forced; REQUEST_MESSAGE's and
SET_MESSAGE_INTERVAL's response target: the flight stack's default; DO_SET_MISSION_CURRENT's reset: no
reset; MISSION_START's last item: the mission's end). An id, a mode or an item index must be a whole number;
ARM takes exactly 0 or 1 and force 0 or 21196. A command not in the table is MAV_RESULT_UNSUPPORTED.

MAV_CMD_REQUEST_MESSAGE answers for every message the vehicle can send on its own (AUTOPILOT_VERSION,
MESSAGE_INTERVAL for param2's id, and every stream of :mod:`autopilot.services.telemetry`); any other id is DENIED
(a value the spec allows that this vehicle does not support: protocol answers such as PARAM_VALUE, and
messages outside the dialect such as PROTOCOL_VERSION).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from helisitl.protocol import dialect
from helisitl.protocol.constants import (
    ARM_FORCE_MAGIC,
    CAPABILITIES,
    CMD_ARM_DISARM,
    CMD_DO_SET_MISSION_CURRENT,
    CMD_DO_SET_MODE,
    CMD_GET_HOME_POSITION,
    CMD_GET_MESSAGE_INTERVAL,
    CMD_MISSION_START,
    CMD_REQUEST_CAPABILITIES,
    CMD_REQUEST_MESSAGE,
    CMD_SET_MESSAGE_INTERVAL,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_UNSUPPORTED,
    MSG_SET_MODE,
)

from .events import HEARTBEAT_NOW, Refusal, Reply, reply

FLIGHT_SW_VERSION = 0x00010000  # 0.1.0 as AUTOPILOT_VERSION packs it (major << 24 | minor << 16 | patch << 8)
# AUTOPILOT_VERSION.uid and uid2 (MAVSDK's hardware_uid is uid2): stable per vehicle, from its system id
UID_BASE = int.from_bytes(b"HELISIT") << 8  # | the system id
UID2_BASE = b"heli-sitl vehicle"  # + the system id: 18 bytes
RESPONSE_TARGETS = (0, 1, 2)  # REQUEST_MESSAGE / SET_MESSAGE_INTERVAL param7: default, requester, broadcast


@dataclass(frozen=True)
class Spec:
    """The parameters (1..7) a command reads, and those of them in which NaN stands for the default."""

    reads: tuple[int, ...] = ()
    nan_default: tuple[int, ...] = ()


COMMANDS = {
    CMD_ARM_DISARM: Spec(reads=(1, 2), nan_default=(2,)),  # arm 0/1; force 0/21196
    CMD_DO_SET_MODE: Spec(reads=(1, 2)),  # mode flags, custom mode (param3, the custom submode, is not ours)
    CMD_REQUEST_CAPABILITIES: Spec(reads=(1,)),  # 1: send AUTOPILOT_VERSION
    CMD_REQUEST_MESSAGE: Spec(reads=(1, 7), nan_default=(7,)),  # message id, response target (param2: see below)
    CMD_SET_MESSAGE_INTERVAL: Spec(reads=(1, 2, 7), nan_default=(7,)),  # message id, interval us, response target
    CMD_GET_MESSAGE_INTERVAL: Spec(reads=(1,)),  # message id
    CMD_GET_HOME_POSITION: Spec(),  # all reserved
    CMD_MISSION_START: Spec(reads=(1, 2), nan_default=(2,)),  # first item, last item
    CMD_DO_SET_MISSION_CURRENT: Spec(reads=(1, 2), nan_default=(2,)),  # item (-1: the current one), reset
}
HANDLED = tuple(COMMANDS)
NO_RESET = 0  # DO_SET_MISSION_CURRENT param2's default; MISSION_START's last item 0: the mission's end

_names_by_id: dict[int, str] = {}


def message_name(msg_id: int) -> str | None:
    """The dialect's name of message ``msg_id``, or None."""
    if not _names_by_id:
        _names_by_id.update({cls.id: name for name, cls in dialect.message_classes().items()})
    return _names_by_id.get(msg_id)


def autopilot_version(sysid: int = 1) -> Reply:
    return reply("AUTOPILOT_VERSION", CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
                 UID_BASE | sysid, list(UID2_BASE) + [sysid])  # fmt: skip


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


def read_params(spec: Spec, params) -> dict[int, float] | None:
    """The parameters ``spec`` reads (1-based; NaN where it stands for the default), or None if one is not
    finite where it must be."""
    out = {}
    for index in spec.reads:
        value = params[index - 1]
        if not math.isfinite(value) and not (index in spec.nan_default and math.isnan(value)):
            return None
        out[index] = value
    return out


def or_default(value: float, default: int) -> int | None:
    """A whole-number parameter whose NaN stands for ``default``."""
    return default if math.isnan(value) else whole(value)


class CommandService:
    handles = ("COMMAND_LONG", "COMMAND_INT", "SET_MODE")

    def __init__(self, helm, streams, sysid: int = 1):
        self.helm, self.streams = helm, streams
        self.sysid = sysid  # for AUTOPILOT_VERSION's uid
        self._said: list = []  # the helm's effects of the command being handled

    @staticmethod
    def _ack(msg, result: int, command: int | None = None) -> Reply:
        command = msg.command if command is None else command
        return reply("COMMAND_ACK", command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())

    def handle(self, msg, now_us: int = 0) -> list:
        """The effects of a COMMAND_LONG, COMMAND_INT or SET_MODE addressed to us, in order."""
        self._said = []
        replies, beat = self._answer(msg)
        return [*self._said, *replies, *([HEARTBEAT_NOW] if beat else [])]

    def _answer(self, msg) -> tuple[list, bool]:
        """(the ack and the effects that follow it, heartbeat now)."""
        if msg.get_type() == "SET_MODE":
            if not msg.base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return [self._ack(msg, MAV_RESULT_UNSUPPORTED, MSG_SET_MODE)], False
            # custom_mode is a uint32 on the wire: always a whole number
            return [self._ack(msg, self._act(self.helm.set_mode(int(msg.custom_mode))), MSG_SET_MODE)], True
        spec = COMMANDS.get(msg.command)
        if spec is None:
            return [self._ack(msg, MAV_RESULT_UNSUPPORTED)], False
        params = command_params(msg)
        p = read_params(spec, params)
        if p is None:
            return [self._ack(msg, MAV_RESULT_DENIED)], False
        result, extra, beat = self._apply(msg.command, p, params)
        return [self._ack(msg, result), *extra], beat

    def _act(self, outcome: tuple[int, list]) -> int:
        """A helm action's MAV_RESULT; what it said goes out before the ack."""
        result, effects = outcome
        self._said += effects
        return result

    def _apply(self, cmd: int, p: dict[int, float], params) -> tuple[int, list[Reply], bool]:
        """(MAV_RESULT, the messages that follow the ack, heartbeat now)."""
        v = self.helm
        if cmd == CMD_ARM_DISARM:
            arm, force = whole(p[1]), or_default(p[2], 0)
            if arm not in (0, 1) or force not in (0, ARM_FORCE_MAGIC):
                return MAV_RESULT_DENIED, [], False
            return self._act(v.arm(arm == 1, force == ARM_FORCE_MAGIC)), [], True
        if cmd == CMD_DO_SET_MODE:
            flags, mode = whole(p[1]), whole(p[2])
            if flags is None or mode is None:
                return MAV_RESULT_DENIED, [], False
            if not flags & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return MAV_RESULT_UNSUPPORTED, [], True
            return self._act(v.set_mode(mode)), [], True
        if cmd == CMD_REQUEST_CAPABILITIES:
            ask = whole(p[1])
            if ask not in (0, 1):
                return MAV_RESULT_DENIED, [], False
            return MAV_RESULT_ACCEPTED, [autopilot_version(self.sysid)] if ask else [], False
        if cmd == CMD_GET_HOME_POSITION:
            return self._request("HOME_POSITION")
        if cmd == CMD_MISSION_START:
            first, last = whole(p[1]), or_default(p[2], NO_RESET)
            if first is None or last is None:
                return MAV_RESULT_DENIED, [], False
            return self._act(v.start_mission(first, last)), [], True
        if cmd == CMD_DO_SET_MISSION_CURRENT:
            seq, reset = whole(p[1]), or_default(p[2], NO_RESET)
            if seq is None or reset not in (0, 1):
                return MAV_RESULT_DENIED, [], False
            return self._act(v.set_mission_current(seq, reset == 1)), [], False
        return self._message_command(cmd, p, params)

    def _message_command(self, cmd: int, p: dict[int, float], params) -> tuple[int, list[Reply], bool]:
        """REQUEST_MESSAGE, SET_MESSAGE_INTERVAL, GET_MESSAGE_INTERVAL: param1 is a message id."""
        msg_id = whole(p[1])
        name = None if msg_id is None else message_name(msg_id)
        if msg_id is None or name is None:  # not a message of the dialect
            return MAV_RESULT_DENIED, [], False
        target = or_default(p.get(7, math.nan), 0)
        if target not in RESPONSE_TARGETS:
            return MAV_RESULT_DENIED, [], False
        if cmd == CMD_GET_MESSAGE_INTERVAL:
            return MAV_RESULT_ACCEPTED, [self._interval_reply(name, msg_id)], False
        if cmd == CMD_SET_MESSAGE_INTERVAL:
            interval = p[2]
            why = self.streams.set_message_interval(name, int(round(interval)))
            if why is not None:
                return MAV_RESULT_DENIED, [Refusal(f"SET_MESSAGE_INTERVAL {name} refused: {why}")], False
            return MAV_RESULT_ACCEPTED, [], False
        if name == "AUTOPILOT_VERSION":
            return MAV_RESULT_ACCEPTED, [autopilot_version(self.sysid)], False
        if name == "MESSAGE_INTERVAL":  # param2: the id whose interval is asked for (common.xml MESSAGE_INTERVAL)
            asked = whole(params[1])
            asked_name = None if asked is None else message_name(asked)
            if asked_name is None:
                return MAV_RESULT_DENIED, [], False
            return MAV_RESULT_ACCEPTED, [self._interval_reply(asked_name, asked)], False
        return self._request(name)

    def _request(self, name: str) -> tuple[int, list[Reply], bool]:
        now = self.streams.message_now(name)
        if now is None:  # not a message this vehicle sends on request
            return MAV_RESULT_DENIED, [], False
        return MAV_RESULT_ACCEPTED, now, False

    def _interval_reply(self, name: str, msg_id: int) -> Reply:
        return reply("MESSAGE_INTERVAL", msg_id, self.streams.message_interval(name))
