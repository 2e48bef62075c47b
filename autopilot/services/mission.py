"""The mission service of the autopilot: the MAVLink mission protocol as a pure state machine.

:class:`MissionServer` takes the protocol messages (any object with the MISSION_* fields) and
the time, and returns what to send (:class:`Reply`: a message name and its fields, which the
shell encodes) and what happened (a new mission installed, the current item set). It keeps the
mission in force: an upload replaces it only when every item has arrived and the whole mission
was checked; any refusal, cancellation or timeout leaves the previous mission as it was.

Protocol (mavlink.io mission protocol): MISSION_COUNT -> MISSION_REQUEST_INT(0..n-1) ->
MISSION_ITEM_INT -> MISSION_ACK; MISSION_REQUEST_LIST -> MISSION_COUNT, then the items on
request (MISSION_ITEM_INT or, for MISSION_REQUEST, MISSION_ITEM); MISSION_CLEAR_ALL ->
MISSION_ACK; MISSION_SET_CURRENT. Out-of-order items are dropped and the expected one is
requested again; a request unanswered for ``ITEM_TIMEOUT_S`` is re-sent up to ``MAX_RETRIES``
times, then the upload is cancelled (MISSION_ACK OPERATION_CANCELLED). Those timeouts are in
wall-clock seconds: they are about the link, which must work also while the simulator is paused.
Fence and rally plans are not supported: their lists are empty and uploads refused. Partial transfers
(MISSION_REQUEST_PARTIAL_LIST, MISSION_WRITE_PARTIAL_LIST) are not supported either: MISSION_ACK
MAV_MISSION_UNSUPPORTED.

One upload at a time: while an upload is in progress, a MISSION_COUNT, MISSION_CLEAR_ALL or
item from another party (system and component id) is refused with MAV_MISSION_DENIED and the upload
goes on untouched; its own partner may restart it with a new MISSION_COUNT, clear it, or cancel it
with MISSION_ACK MAV_MISSION_OPERATION_CANCELLED (of the upload's mission type). Any other MISSION_ACK
ends no upload: the ACCEPTED with which a client closes its download of the mission (MAVSDK sends it
right before it starts an upload) is only the end of that download. An upload that timed out (no item
after the last retry) frees the lock. An item when no upload of its mission type is in progress is
answered with MISSION_ACK MAV_MISSION_ERROR, except a repeat of the last item of the upload that just
ended from its partner (our final MISSION_ACK was lost): that gets the same final MISSION_ACK again.

Items: NAV_WAYPOINT (param1 hold s, param2 acceptance radius m, param4 yaw deg, NaN keeps the
heading), NAV_LOITER_TIME (param1 time s), NAV_LAND (descend to the item's altitude, normally
the ground, slowly; the SPA keeps the vehicle inside the Z boundary, and there is no ground
contact to land on, so the vehicle holds there), DO_CHANGE_SPEED (param2 m/s, -1 no change).
Frames: MAV_FRAME_LOCAL_NED (metres; in MISSION_ITEM_INT x/y are metres x 1e4 by the spec),
MAV_FRAME_GLOBAL(_INT) and MAV_FRAME_GLOBAL_RELATIVE_ALT(_INT) (degrees x 1e7; altitude AMSL or
above the origin), converted to local NED with the published origin (GPS_GLOBAL_ORIGIN).
A LOITER_TIME or LAND at latitude = longitude = 0 in a global frame means "where you are".

MAVProxy (and QGC) send local-frame x/y in MISSION_ITEM_INT scaled by 1e7, not 1e4 (ARCHITECTURE.md, Dependencies).
``local_scale`` 0 (the default; ``heli-autopilot --mission-local-scale``) decides per upload:
the spec's 1e4, unless that reading refuses the mission with a point at least ``FAR_M`` (1 km)
away while the 1e7 reading admits every point: then 1e7 (a 5 m waypoint from MAVProxy reads as
5 km at 1e4), and a STATUSTEXT says so. The numbers alone cannot tell a spec sender's 5 km from
MAVProxy's 5 m; the rule only ever picks the reading that every boundary admits, and a spec
sender's mistake below 1 km is still refused. 10000 or 10000000 fixes the scale. Items are
stored as received, so a download returns exactly what was uploaded, whatever the scaling.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, field, replace

from helisitl.protocol.constants import (
    DO_CHANGE_SPEED,
    FRAME_GLOBAL_RELATIVE_ALT,
    FRAME_GLOBAL_RELATIVE_ALT_INT,
    FRAME_LOCAL_NED,
    GLOBAL_FRAMES,
    GLOBAL_SCALE,
    LOCAL_SCALE_MAVPROXY,
    LOCAL_SCALE_SPEC,
    MISSION_RESULT_NAMES,
    MISSION_TYPE_ALL,
    MISSION_TYPE_FENCE,
    MISSION_TYPE_MISSION,
    MISSION_TYPE_RALLY,
    NAV_LAND,
    NAV_LOITER_TIME,
    NAV_WAYPOINT,
)

from .waypoints import DEFAULT_ACCEPTANCE_M, Leg

NAV_COMMANDS = (NAV_WAYPOINT, NAV_LOITER_TIME, NAV_LAND)
COMMAND_NAMES = {NAV_WAYPOINT: "NAV_WAYPOINT", NAV_LOITER_TIME: "NAV_LOITER_TIME", NAV_LAND: "NAV_LAND",
                 DO_CHANGE_SPEED: "DO_CHANGE_SPEED"}  # fmt: skip
RELATIVE_FRAMES = (FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_RELATIVE_ALT_INT)
NAV_FRAMES = (FRAME_LOCAL_NED, *GLOBAL_FRAMES)

# MAV_MISSION_RESULT, by the short names this module uses
_R = {name[len("MAV_MISSION_") :]: value for value, name in MISSION_RESULT_NAMES.items()}
ACCEPTED, ERROR, UNSUPPORTED_FRAME, UNSUPPORTED, NO_SPACE, INVALID = (
    _R[k] for k in ("ACCEPTED", "ERROR", "UNSUPPORTED_FRAME", "UNSUPPORTED", "NO_SPACE", "INVALID")
)
INVALID_PARAM1, INVALID_PARAM2, INVALID_PARAM3, INVALID_PARAM4, INVALID_PARAM5_X, INVALID_PARAM6_Y, INVALID_PARAM7 = (
    _R[f"INVALID_PARAM{k}"] for k in ("1", "2", "3", "4", "5_X", "6_Y", "7")
)
INVALID_SEQUENCE, DENIED, OPERATION_CANCELLED = (_R[k] for k in ("INVALID_SEQUENCE", "DENIED", "OPERATION_CANCELLED"))
RESULT_NAMES = MISSION_RESULT_NAMES

MISSION_TYPES = (MISSION_TYPE_MISSION, MISSION_TYPE_FENCE, MISSION_TYPE_RALLY, MISSION_TYPE_ALL)  # MAV_MISSION_TYPE
PARTIAL_LISTS = ("MISSION_REQUEST_PARTIAL_LIST", "MISSION_WRITE_PARTIAL_LIST")
MAX_ITEMS = 500
ITEM_TIMEOUT_S = 0.5
MAX_RETRIES = 5
MAX_SPEED = 10.0  # m/s, the largest DO_CHANGE_SPEED accepted
SPEC_SCALE, MAVPROXY_SCALE = LOCAL_SCALE_SPEC, LOCAL_SCALE_MAVPROXY
FAR_M = 1000.0
EARTH_RADIUS = 6_378_137.0


@dataclass(frozen=True)
class Item:
    """One mission item exactly as it arrived (``is_int``: from MISSION_ITEM_INT, x/y integers)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: float | int
    y: float | int
    z: float
    is_int: bool = True

    @classmethod
    def from_msg(cls, msg) -> Item:
        is_int = msg.get_type() == "MISSION_ITEM_INT"
        return cls(msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue, msg.param1, msg.param2,
                   msg.param3, msg.param4, msg.x, msg.y, msg.z, is_int)  # fmt: skip

    def position(self, origin, local_scale: float) -> tuple[float | None, float | None, float]:
        """Local NED of a navigation item (x or y None: "where you are")."""
        if self.frame == FRAME_LOCAL_NED:
            k = local_scale if self.is_int else 1.0
            return self.x / k, self.y / k, float(self.z)
        k = GLOBAL_SCALE if self.is_int else 1.0
        lat, lon = self.x / k, self.y / k
        lat0, lon0, alt0 = origin
        down = -float(self.z) if self.frame in RELATIVE_FRAMES else alt0 - float(self.z)
        if lat == 0.0 and lon == 0.0 and self.command in (NAV_LOITER_TIME, NAV_LAND):
            return None, None, down
        north = math.radians(lat - lat0) * EARTH_RADIUS
        east = math.radians(lon - lon0) * EARTH_RADIUS * math.cos(math.radians(lat0))
        return north, east, down

    def as_float_fields(self, local_scale: float) -> Item:
        """The same item for MISSION_ITEM (floats, unscaled), for a legacy download."""
        if not self.is_int:
            return self
        k = local_scale if self.frame == FRAME_LOCAL_NED else (GLOBAL_SCALE if self.frame in GLOBAL_FRAMES else 1.0)
        return replace(self, x=self.x / k, y=self.y / k, is_int=False)


def check_item(item: Item) -> int:
    """The MAV_MISSION_RESULT of one item on its own (ACCEPTED if it is usable)."""
    if item.command not in COMMAND_NAMES:
        return UNSUPPORTED
    params = (item.param1, item.param2, item.param3, item.param4, item.x, item.y, item.z)
    codes = (INVALID_PARAM1, INVALID_PARAM2, INVALID_PARAM3, INVALID_PARAM4, INVALID_PARAM5_X, INVALID_PARAM6_Y,
             INVALID_PARAM7)  # fmt: skip
    if item.command == DO_CHANGE_SPEED:
        speed = item.param2
        if not math.isfinite(speed):
            return INVALID_PARAM2
        if speed not in (-1.0, -2.0) and not 0.0 < speed <= MAX_SPEED:
            return INVALID_PARAM2
        return ACCEPTED
    if item.frame not in NAV_FRAMES:
        return UNSUPPORTED_FRAME
    for index, value in enumerate(params):
        # a NaN yaw (param4) means "keep the heading" (MAV_CMD_NAV_WAYPOINT); param3 (pass
        # radius, loiter radius) is not used by a helicopter that stops at every point
        if index in (2, 3) and math.isnan(value):
            continue
        if not math.isfinite(value):
            return codes[index]
    if item.param1 < 0.0:
        return INVALID_PARAM1  # hold or loiter time
    if item.command == NAV_WAYPOINT and item.param2 < 0.0:
        return INVALID_PARAM2  # acceptance radius
    if item.frame in GLOBAL_FRAMES:
        k = GLOBAL_SCALE if item.is_int else 1.0
        if abs(item.x / k) > 90.0:
            return INVALID_PARAM5_X
        if abs(item.y / k) > 180.0:
            return INVALID_PARAM6_Y
    return ACCEPTED


def legs_from_items(items, origin, local_scale: float) -> list[Leg]:
    legs, speed = [], None
    for item in items:
        if item.command == DO_CHANGE_SPEED:
            if item.param2 > 0:
                speed = float(item.param2)
            continue
        x, y, z = item.position(origin, local_scale)
        yaw = None
        hold = float(item.param1)
        radius = DEFAULT_ACCEPTANCE_M
        if item.command == NAV_WAYPOINT:
            yaw = None if math.isnan(item.param4) else math.radians(item.param4)
            radius = float(item.param2) if item.param2 > 0 else DEFAULT_ACCEPTANCE_M
        elif item.command == NAV_LAND:
            yaw = None if math.isnan(item.param4) else math.radians(item.param4)
            hold = 0.0
        legs.append(Leg(item.seq, (x, y, z), yaw, hold, radius, speed, item.command == NAV_LAND))
        speed = None
    return legs


def check_admissible(legs, envelope) -> tuple[int, int | None]:
    """Refuse a leg whose point lies outside every boundary the axis will have over the horizon
    (``envelope``: per axis X, Y, Z the lowest lower and the highest upper bound)."""
    codes = (INVALID_PARAM5_X, INVALID_PARAM6_Y, INVALID_PARAM7)
    for leg in legs:
        for value, (lo, hi), code in zip(leg.target, envelope, codes, strict=True):
            if value is not None and not lo <= value <= hi:
                return code, leg.seq
    return ACCEPTED, None


def plan_mission(items, origin, envelope, local_scale: float = 0.0) -> tuple[int, int | None, float, list[Leg]]:
    """Whole-mission check: (result, offending seq, local scale used, legs)."""
    scale = local_scale or SPEC_SCALE
    legs = legs_from_items(items, origin, scale)
    result, seq = check_admissible(legs, envelope)
    if result == ACCEPTED:
        return ACCEPTED, None, scale, legs
    far = any(i.frame == FRAME_LOCAL_NED and i.is_int and i.command in NAV_COMMANDS
              and max(abs(i.x), abs(i.y)) / SPEC_SCALE >= FAR_M for i in items)  # fmt: skip
    if not local_scale and far:
        wide = legs_from_items(items, origin, MAVPROXY_SCALE)
        if check_admissible(wide, envelope)[0] == ACCEPTED:
            return ACCEPTED, None, MAVPROXY_SCALE, wide
    return result, seq, scale, []


def mission_id(items) -> int:
    """An opaque id of a mission (nonzero), for logs and MISSION_CURRENT comparisons."""
    text = repr([(i.frame, i.command, i.param1, i.param2, i.param3, i.param4, i.x, i.y, i.z) for i in items])
    return zlib.crc32(text.encode()) or 1


@dataclass(frozen=True)
class Reply:
    """A message to send: ``name`` (e.g. "MISSION_ACK") and the fields of its encoder."""

    name: str
    fields: dict


@dataclass(frozen=True)
class Installed:
    """A new mission is in force (possibly empty, after a clear)."""

    items: tuple
    legs: tuple
    local_scale: float


@dataclass(frozen=True)
class SetCurrent:
    seq: int


@dataclass(frozen=True)
class Refused:
    result: int
    seq: int | None
    why: str


@dataclass
class _Upload:
    partner: tuple[int, int]
    count: int
    items: list = field(default_factory=list)
    requested_at: float = 0.0
    retries: int = 0


@dataclass
class MissionServer:
    """The vehicle's side of the mission protocol; ``items`` is the mission in force."""

    origin: tuple[float, float, float]
    envelope: object = None  # callable () -> [(lo, hi)] * 3 (X, Y, Z) over the horizon
    local_scale: float = 0.0
    items: tuple = ()
    legs: tuple = ()
    scale_used: float = SPEC_SCALE
    upload: _Upload | None = None
    # (partner, seq of its last item, the final MISSION_ACK) of the upload that ended last: its repeat is re-acked
    last_upload: tuple | None = None

    # -- helpers ----------------------------------------------------------------------------
    @staticmethod
    def _ack(partner, result: int, mission_type: int = MISSION_TYPE_MISSION) -> Reply:
        return Reply("MISSION_ACK", dict(target_system=partner[0], target_component=partner[1], type=result,
                                         mission_type=mission_type))  # fmt: skip

    def _request(self, now: float) -> Reply:
        up = self.upload
        up.requested_at = now
        return Reply("MISSION_REQUEST_INT", dict(target_system=up.partner[0], target_component=up.partner[1],
                                                 seq=len(up.items), mission_type=MISSION_TYPE_MISSION))  # fmt: skip

    def _install(self, items, legs, scale) -> Installed:
        self.items, self.legs, self.scale_used = tuple(items), tuple(legs), scale
        return Installed(self.items, self.legs, scale)

    def _envelope(self):
        inf = math.inf
        return self.envelope() if self.envelope is not None else [(-inf, inf)] * 3

    # -- the protocol -----------------------------------------------------------------------
    def handle(self, msg, now: float) -> tuple[list[Reply], list]:
        """Replies to send and events, for one received message."""
        kind = msg.get_type()
        partner = (msg.get_srcSystem(), msg.get_srcComponent())
        mission_type = getattr(msg, "mission_type", MISSION_TYPE_MISSION)
        if kind in ("MISSION_COUNT", "MISSION_CLEAR_ALL") and self._busy_with_other(partner):
            why = f"a mission upload from {self.upload.partner[0]}/{self.upload.partner[1]} is in progress"
            return [self._ack(partner, DENIED, mission_type)], [Refused(DENIED, None, why)]
        if kind == "MISSION_COUNT":
            if mission_type != MISSION_TYPE_MISSION:
                return [self._ack(partner, UNSUPPORTED, mission_type)], []
            if msg.count > MAX_ITEMS:
                return [self._ack(partner, NO_SPACE)], [Refused(NO_SPACE, None, f"more than {MAX_ITEMS} items")]
            if msg.count == 0:  # an empty upload clears the mission (spec)
                self.upload = None
                return [self._ack(partner, ACCEPTED)], [self._install((), (), self.scale_used)]
            self.upload = _Upload(partner, msg.count)  # a new COUNT from the partner restarts its upload
            self.last_upload = None
            return [self._request(now)], []
        if kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            return self._on_item(msg, partner, now)
        if kind == "MISSION_REQUEST_LIST":
            count = len(self.items) if mission_type == MISSION_TYPE_MISSION else 0
            return [Reply("MISSION_COUNT", dict(target_system=partner[0], target_component=partner[1], count=count,
                                                mission_type=mission_type))], []  # fmt: skip
        if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            if mission_type != MISSION_TYPE_MISSION or not 0 <= msg.seq < len(self.items):
                return [self._ack(partner, INVALID_SEQUENCE, mission_type)], []
            item = self.items[msg.seq]
            name = "MISSION_ITEM_INT"
            if kind == "MISSION_REQUEST":  # legacy: floats, unscaled
                item, name = item.as_float_fields(self.scale_used), "MISSION_ITEM"
            elif not item.is_int:
                k = GLOBAL_SCALE if item.frame in GLOBAL_FRAMES else self.scale_used
                item = replace(item, x=int(round(item.x * k)), y=int(round(item.y * k)), is_int=True)
            return [Reply(name, self._item_fields(item, partner))], []
        if kind == "MISSION_CLEAR_ALL":
            if mission_type not in MISSION_TYPES:  # no such list: nothing cleared, an upload in progress goes on
                return [self._ack(partner, UNSUPPORTED, mission_type)], []
            self.upload = None
            clears = mission_type in (MISSION_TYPE_MISSION, MISSION_TYPE_ALL)
            events = [self._install((), (), self.scale_used)] if clears else []
            return [self._ack(partner, ACCEPTED, mission_type)], events
        if kind == "MISSION_SET_CURRENT":
            if 0 <= msg.seq < len(self.items):
                return [], [SetCurrent(msg.seq)]
            return [], [Refused(INVALID_SEQUENCE, msg.seq, f"no mission item {msg.seq}")]
        if kind == "MISSION_ACK":
            return self._on_ack(msg, partner, mission_type)
        if kind in PARTIAL_LISTS:  # partial transfers are not supported: said, not left unanswered
            return [self._ack(partner, UNSUPPORTED, mission_type)], []
        return [], []

    def _on_ack(self, msg, partner, mission_type) -> tuple[list[Reply], list]:
        """A MISSION_ACK ends the upload only as the spec's cancellation by its partner; any other (the
        ACCEPTED closing the partner's download of the mission, an ack of another mission type) ends none."""
        up = self.upload
        cancels = msg.type == OPERATION_CANCELLED and mission_type == MISSION_TYPE_MISSION
        if up is not None and partner == up.partner and cancels:
            self.upload = None
            why = f"upload cancelled by {partner[0]}/{partner[1]} at item {len(up.items)}"
            return [], [Refused(OPERATION_CANCELLED, len(up.items), why)]
        return [], []

    def _busy_with_other(self, partner) -> bool:
        """An upload from another party is in progress (:meth:`tick` gives a timed-out one up)."""
        return self.upload is not None and self.upload.partner != partner

    @staticmethod
    def _item_fields(item: Item, partner) -> dict:
        return dict(target_system=partner[0], target_component=partner[1], seq=item.seq, frame=item.frame,
                    command=item.command, current=item.current, autocontinue=item.autocontinue,
                    param1=item.param1, param2=item.param2, param3=item.param3, param4=item.param4, x=item.x,
                    y=item.y, z=item.z, mission_type=MISSION_TYPE_MISSION)  # fmt: skip

    def _on_item(self, msg, partner, now):
        up = self.upload
        mission_type = getattr(msg, "mission_type", MISSION_TYPE_MISSION)
        if up is not None and partner != up.partner:
            return [self._ack(partner, DENIED, mission_type)], []  # not the upload's partner: it goes on
        if up is None or mission_type != MISSION_TYPE_MISSION:
            last = self.last_upload
            if last is not None and last[:2] == (partner, msg.seq) and mission_type == MISSION_TYPE_MISSION:
                return [last[2]], []  # the partner missed our final ack: the same answer again
            return [self._ack(partner, ERROR, mission_type)], []  # no upload of this type in progress
        expected = len(up.items)
        if msg.seq < expected:
            return [], []  # a duplicate answer to a re-sent request
        if msg.seq > expected:
            return [self._request(now)], []  # out of order: ask again for the one we need
        item = Item.from_msg(msg)
        result = check_item(item)
        if result != ACCEPTED:
            why = f"item {item.seq} ({COMMAND_NAMES.get(item.command, item.command)}): {RESULT_NAMES[result]}"
            return self._end_upload(result, item.seq), [Refused(result, item.seq, why)]
        up.items.append(item)
        up.retries = 0
        if len(up.items) < up.count:
            return [self._request(now)], []
        result, seq, scale, legs = plan_mission(up.items, self.origin, self._envelope(), self.local_scale)
        if result != ACCEPTED:
            why = f"item {seq} lies outside every boundary: {RESULT_NAMES[result]}"
            return self._end_upload(result, item.seq), [Refused(result, seq, why)]
        return self._end_upload(ACCEPTED, item.seq), [self._install(up.items, legs, scale)]

    def _end_upload(self, result: int, last_seq: int) -> list[Reply]:
        """The final MISSION_ACK of the upload in progress, remembered for a repeat of its last item."""
        partner = self.upload.partner
        ack = self._ack(partner, result)
        self.upload, self.last_upload = None, (partner, last_seq, ack)
        return [ack]

    def tick(self, now: float) -> tuple[list[Reply], list]:
        """Re-send an unanswered request, or give the upload up."""
        up = self.upload
        if up is None or now - up.requested_at < ITEM_TIMEOUT_S:
            return [], []
        if up.retries >= MAX_RETRIES:
            self.upload = None
            why = f"upload cancelled: item {len(up.items)} not received after {MAX_RETRIES} retries"
            return [self._ack(up.partner, OPERATION_CANCELLED)], [Refused(OPERATION_CANCELLED, len(up.items), why)]
        up.retries += 1
        return [self._request(now)], []
