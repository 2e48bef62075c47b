"""Mission items as a ground station writes them: natural units, converted to and from the wire.

Local-frame (MAV_FRAME_LOCAL_NED) x, y, z are metres north, east, down; global frames carry
latitude and longitude in degrees and the altitude in metres. On the wire (MISSION_ITEM_INT)
local x/y are metres x 1e4, as the MAVLink spec says (``local_scale``), global ones degrees x 1e7.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from helisitl.protocol.constants import (
    DO_CHANGE_SPEED,
    FRAME_GLOBAL_RELATIVE_ALT_INT,
    FRAME_LOCAL_NED,
    FRAME_MISSION,
    FRAME_NAMES,
    GLOBAL_FRAMES,
    GLOBAL_SCALE,
    LOCAL_SCALE_SPEC,
    NAV_LAND,
    NAV_LOITER_TIME,
    NAV_WAYPOINT,
)

COMMAND_NAMES = {NAV_WAYPOINT: "NAV_WAYPOINT", NAV_LOITER_TIME: "NAV_LOITER_TIME", NAV_LAND: "NAV_LAND",
                 DO_CHANGE_SPEED: "DO_CHANGE_SPEED"}  # fmt: skip
SPEC_SCALE = LOCAL_SCALE_SPEC


def _float32(value: float) -> float:
    return float(struct.unpack("<f", struct.pack("<f", value))[0]) if math.isfinite(value) else float(value)


def _same(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


@dataclass(frozen=True, eq=False)
class MissionItem:
    command: int = NAV_WAYPOINT
    frame: int = FRAME_LOCAL_NED
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    autocontinue: int = 1

    def __post_init__(self):
        # params and z travel as float32: keep them as the wire carries them, so that an item
        # equals itself downloaded (0.3 comes back as 0.30000001192092896)
        for name in ("param1", "param2", "param3", "param4", "z"):
            object.__setattr__(self, name, _float32(getattr(self, name)))

    # -- the four item kinds --------------------------------------------------------------
    @classmethod
    def waypoint(cls, x, y, z, *, hold=0.0, radius=0.0, yaw=None, frame=FRAME_LOCAL_NED) -> MissionItem:
        """Fly to (x, y, z), hold ``hold`` s; ``radius`` m acceptance (0: the vehicle's default);
        ``yaw`` in degrees (None keeps the heading)."""
        return cls(NAV_WAYPOINT, frame, float(hold), float(radius), 0.0, math.nan if yaw is None else float(yaw),
                   float(x), float(y), float(z))  # fmt: skip

    @classmethod
    def loiter(cls, x, y, z, seconds, frame=FRAME_LOCAL_NED) -> MissionItem:
        return cls(NAV_LOITER_TIME, frame, float(seconds), 0.0, 0.0, 0.0, float(x), float(y), float(z))

    @classmethod
    def land(cls, x, y, z=0.0, *, yaw=None, frame=FRAME_LOCAL_NED) -> MissionItem:
        return cls(NAV_LAND, frame, 0.0, 0.0, 0.0, math.nan if yaw is None else float(yaw), float(x), float(y),
                   float(z))  # fmt: skip

    @classmethod
    def speed(cls, metres_per_second) -> MissionItem:
        return cls(DO_CHANGE_SPEED, FRAME_MISSION, 1.0, float(metres_per_second), -1.0, 0.0, 0.0, 0.0, 0.0)

    # -- wire -------------------------------------------------------------------------------
    def _xy_scale(self, local_scale: float) -> float:
        if self.frame in GLOBAL_FRAMES:
            return GLOBAL_SCALE
        return local_scale if self.frame == FRAME_LOCAL_NED else 1.0

    def to_msg(self, mav, target, seq: int, local_scale: float = SPEC_SCALE, current: int = 0):
        k = self._xy_scale(local_scale)
        return mav.mission_item_int_encode(target[0], target[1], seq, self.frame, self.command, current,
                                           self.autocontinue, self.param1, self.param2, self.param3, self.param4,
                                           int(round(self.x * k)), int(round(self.y * k)), self.z, 0)  # fmt: skip

    @classmethod
    def from_msg(cls, msg, local_scale: float = SPEC_SCALE) -> MissionItem:
        item = cls(msg.command, msg.frame, msg.param1, msg.param2, msg.param3, msg.param4, 0.0, 0.0, msg.z,
                   msg.autocontinue)  # fmt: skip
        k = item._xy_scale(local_scale) if msg.get_type() == "MISSION_ITEM_INT" else 1.0
        return cls(msg.command, msg.frame, msg.param1, msg.param2, msg.param3, msg.param4, msg.x / k, msg.y / k,
                   msg.z, msg.autocontinue)  # fmt: skip

    def wire_fields(self) -> tuple:
        return (self.command, self.frame, self.param1, self.param2, self.param3, self.param4, self.x, self.y, self.z,
                self.autocontinue)  # fmt: skip

    def __eq__(self, other) -> bool:
        if not isinstance(other, MissionItem):
            return NotImplemented
        return all(_same(a, b) for a, b in zip(self.wire_fields(), other.wire_fields(), strict=True))

    def __hash__(self) -> int:
        return hash(tuple("nan" if isinstance(v, float) and math.isnan(v) else v for v in self.wire_fields()))

    def describe(self) -> str:
        name = COMMAND_NAMES.get(self.command, str(self.command))
        if self.command == DO_CHANGE_SPEED:
            return f"{name} {self.param2:g} m/s"
        where = (f"lat {self.x:.7f} lon {self.y:.7f} alt {self.z:g} m" if self.frame in GLOBAL_FRAMES
                 else f"x {self.x:g} y {self.y:g} z {self.z:g} m")  # fmt: skip
        extra = ""
        if self.command == NAV_WAYPOINT:
            yaw = "keep" if math.isnan(self.param4) else f"{self.param4:g} deg"
            extra = f" hold {self.param1:g} s, radius {self.param2:g} m, yaw {yaw}"
        elif self.command == NAV_LOITER_TIME:
            extra = f" for {self.param1:g} s"
        return f"{name} {FRAME_NAMES.get(self.frame, self.frame)} {where}{extra}"


__all__ = ["MissionItem", "FRAME_LOCAL_NED", "FRAME_GLOBAL_RELATIVE_ALT_INT", "NAV_WAYPOINT", "NAV_LOITER_TIME",
           "NAV_LAND", "DO_CHANGE_SPEED"]  # fmt: skip
