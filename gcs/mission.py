"""The mission protocol from the ground station's side: upload (MISSION_COUNT, then the items the vehicle
asks for), download, clear, start, set current, and progress from MISSION_CURRENT / MISSION_ITEM_REACHED.

Requests the vehicle may not have heard (COUNT until the first item request, REQUEST_LIST, item requests,
CLEAR_ALL, SET_CURRENT) are re-sent by :meth:`Vehicle.wait_for` in wall time, since they are about the
link; a refusal raises :class:`~gcs.errors.Refused` with the MAV_MISSION_RESULT the vehicle answered.
"""

from __future__ import annotations

from helisitl.protocol.constants import (
    CMD_MISSION_START,
    MISSION_ACCEPTED,
    MISSION_RESULT_NAMES,
    MISSION_STATE_COMPLETE,
    MISSION_TYPE_MISSION,
)

from .errors import Refused
from .items import MissionItem


class MissionService:
    def __init__(self, vehicle):
        self.v = vehicle

    def upload(self, items, timeout_sim: float = 10.0) -> None:
        """Send ``items`` (MissionItem list) with the mission protocol; raises Refused with the
        MAV_MISSION_RESULT the vehicle answered (the old mission then stays in force)."""
        v, items = self.v, list(items)
        count_msg = v.mav.mission_count_encode(*v.target, len(items), MISSION_TYPE_MISSION)
        v.send(count_msg)
        started = False

        def wanted(m):
            if not v.for_me(m) or getattr(m, "mission_type", MISSION_TYPE_MISSION) != MISSION_TYPE_MISSION:
                return False
            return m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK")

        last_sent = None
        while True:
            resend = None if started else lambda: v.send(count_msg)  # COUNT again until the first request
            msg = v.wait_for(wanted, "mission upload", timeout_sim, resend=resend)
            if msg.get_type() == "MISSION_ACK":
                if msg.type == MISSION_ACCEPTED and (last_sent == len(items) - 1 or not items):
                    return
                if msg.type == MISSION_ACCEPTED:
                    continue  # a stale ack of an earlier upload
                why = MISSION_RESULT_NAMES.get(msg.type, str(msg.type))
                detail = next((t for t in reversed(v.texts) if t.startswith("mission refused")), "")
                raise Refused("mission upload", msg.type, why + (f" ({detail})" if detail else ""))
            if not 0 <= msg.seq < len(items):
                continue
            started = True
            v.send(items[msg.seq].to_msg(v.mav, v.target, msg.seq, current=int(msg.seq == 0)))
            last_sent = msg.seq

    def download(self, timeout_sim: float = 10.0) -> list[MissionItem]:
        v = self.v
        request_list = v.mav.mission_request_list_encode(*v.target, MISSION_TYPE_MISSION)
        v.send(request_list)
        count = v.wait_for(
            lambda m: m.get_type() == "MISSION_COUNT" and v.for_me(m) and m.mission_type == MISSION_TYPE_MISSION,
            "mission download (count)",
            timeout_sim,
            resend=lambda: v.send(request_list),
        ).count
        items = []
        for seq in range(count):
            request = v.mav.mission_request_int_encode(*v.target, seq, MISSION_TYPE_MISSION)
            v.send(request)
            msg = v.wait_for(
                lambda m, s=seq: m.get_type() == "MISSION_ITEM_INT" and v.for_me(m) and m.seq == s,
                f"mission download (item {seq})",
                timeout_sim,
                resend=lambda r=request: v.send(r),
            )
            items.append(MissionItem.from_msg(msg))
        v.send(v.mav.mission_ack_encode(*v.target, MISSION_ACCEPTED, MISSION_TYPE_MISSION))
        return items

    def clear(self, timeout_sim: float = 10.0) -> None:
        v = self.v
        msg = v.mav.mission_clear_all_encode(*v.target, MISSION_TYPE_MISSION)
        v.send(msg)
        ack = v.wait_for(lambda m: m.get_type() == "MISSION_ACK" and v.for_me(m), "mission clear", timeout_sim,
                         resend=lambda: v.send(msg))  # fmt: skip
        if ack.type != MISSION_ACCEPTED:
            raise Refused("mission clear", ack.type, MISSION_RESULT_NAMES.get(ack.type, "?"))

    def start(self, first: int = 0) -> None:
        """MAV_CMD_MISSION_START: fly from item ``first`` (switches to mode mission)."""
        self.v.command(CMD_MISSION_START, float(first), what="mission start")

    def set_current(self, seq: int, timeout_sim: float = 10.0) -> None:
        v = self.v
        msg = v.mav.mission_set_current_encode(*v.target, seq)
        v.send(msg)
        v.wait_for(lambda m: m.get_type() == "MISSION_CURRENT" and v.from_vehicle(m) and m.seq == seq,
                   f"mission set current {seq}", timeout_sim, resend=lambda: v.send(msg))  # fmt: skip

    def progress(self) -> tuple[int, int, int] | None:
        """(current item, item count, MISSION_STATE) from the last MISSION_CURRENT."""
        msg = self.v.last.get("MISSION_CURRENT")
        return None if msg is None else (msg.seq, msg.total, msg.mission_state)

    def wait_reached(self, seq: int, timeout_sim: float = 60.0) -> None:
        self.v.wait_until(lambda v: seq in v.reached, timeout_sim, f"mission item {seq} reached")

    def wait_complete(self, timeout_sim: float = 120.0) -> None:
        self.v.wait_until(lambda v: (p := v.mission.progress()) is not None and p[2] == MISSION_STATE_COMPLETE,
                          timeout_sim, "mission complete")  # fmt: skip
