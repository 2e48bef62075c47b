"""The mission protocol's state machine as real clients drive it (sans-IO: no bus).

MAVSDK 4.1 closes its download of the (empty) mission with MISSION_ACK ACCEPTED and starts its upload at
once; the vehicle took that ACK for its partner giving the upload up, and, reading the ACK after the
MISSION_COUNT (two subscriptions), requested item 0 and then nothing.
"""

import pytest

from autopilot.services import mission as m
from gcs import MissionItem
from helisitl.protocol import dialect
from helisitl.protocol.constants import (
    FRAME_GLOBAL_RELATIVE_ALT_INT,
    GCS_COMPID,
    MISSION_TYPE_FENCE,
    MISSION_TYPE_MISSION,
    NAV_WAYPOINT,
)

ORIGIN = (47.397742, 8.545594, 488.0)
ENVELOPE = [(-50.0, 50.0), (-50.0, 50.0), (-60.0, 0.0)]
MAVSDK = (245, GCS_COMPID)  # MAVSDK's default system id (FACTS.md)
MAV = dialect.new_mav(*MAVSDK)


def msg(encoded, src=MAVSDK):
    return MAV.decode(bytearray(encoded.pack(dialect.new_mav(*src))))


def five(frame=None):
    if frame is None:
        return [MissionItem.waypoint(float(k), 1.0, -10.0) for k in range(5)]
    lat0, lon0, _ = ORIGIN
    return [MissionItem.waypoint(lat0 + k * 1e-5, lon0, 10.0, frame=frame) for k in range(5)]


def ack_of(replies):
    return [(r.name, r.fields["type"]) for r in replies if r.name == "MISSION_ACK"]


class Client:
    """What MAVSDK's mission_raw does, one message at a time; every reply the vehicle sent is kept."""

    def __init__(self, server, src=MAVSDK):
        self.server, self.src, self.now, self.replies = server, src, 0.0, []

    def send(self, encoded):
        self.now += 0.01
        replies, events = self.server.handle(msg(encoded, self.src), self.now)
        self.replies += replies
        return replies, events

    def download_empty(self):
        (count,), _ = self.send(MAV.mission_request_list_encode(1, 1, MISSION_TYPE_MISSION))
        assert count.name == "MISSION_COUNT" and count.fields["count"] == 0
        return MAV.mission_ack_encode(1, 1, m.ACCEPTED, MISSION_TYPE_MISSION)

    def upload(self, items, ack_after_count=None):
        """The upload; ``ack_after_count``: a MISSION_ACK handled right after the MISSION_COUNT (as the
        autopilot read MAVSDK's download-closing ACK when it came on its own subscription)."""
        replies, _ = self.send(MAV.mission_count_encode(1, 1, len(items), MISSION_TYPE_MISSION))
        if ack_after_count is not None:
            assert self.send(ack_after_count)[0] == []  # the ack of a download asks for nothing
        installed = []
        while replies and replies[-1].name == "MISSION_REQUEST_INT":
            seq = replies[-1].fields["seq"]
            replies, events = self.send(items[seq].to_msg(MAV, (1, 1), seq))
            installed += [e for e in events if isinstance(e, m.Installed)]
        return ack_of(replies), installed


@pytest.mark.parametrize("reordered", [False, True], ids=["in-order", "ack-read-after-count"])
def test_mavsdk_download_of_the_empty_mission_then_uploads_in_local_and_global_frames_back_to_back(reordered):
    server = m.MissionServer(ORIGIN, envelope=lambda: ENVELOPE)
    client = Client(server)
    for items in (five(), five(FRAME_GLOBAL_RELATIVE_ALT_INT), five()):
        closing = client.download_empty() if not server.items else None
        if closing is not None and not reordered:
            assert client.send(closing)[0] == []
        result, installed = client.upload(items, ack_after_count=closing if reordered else None)
        assert result == [("MISSION_ACK", m.ACCEPTED)]
        assert len(installed) == 1 and [i.seq for i in installed[0].items] == [0, 1, 2, 3, 4]
        assert server.upload is None
        # every item was requested once, in order
        requested = [r.fields["seq"] for r in client.replies if r.name == "MISSION_REQUEST_INT"]
        assert requested == [0, 1, 2, 3, 4]
        client.replies.clear()
        server.handle(msg(MAV.mission_clear_all_encode(1, 1, MISSION_TYPE_MISSION)), client.now)


def test_only_the_partners_operation_cancelled_of_the_mission_type_cancels_an_upload():
    server = m.MissionServer(ORIGIN, envelope=lambda: ENVELOPE)
    client = Client(server)
    client.send(MAV.mission_count_encode(1, 1, 3, MISSION_TYPE_MISSION))
    for ack in (MAV.mission_ack_encode(1, 1, m.ACCEPTED, MISSION_TYPE_MISSION),  # closes a download
                MAV.mission_ack_encode(1, 1, m.OPERATION_CANCELLED, MISSION_TYPE_FENCE),  # another plan
                MAV.mission_ack_encode(1, 1, m.ERROR, MISSION_TYPE_MISSION)):  # fmt: skip
        assert client.send(ack)[0] == [] and server.upload is not None
    other = Client(server, src=(255, GCS_COMPID))
    other.send(MAV.mission_ack_encode(1, 1, m.OPERATION_CANCELLED, MISSION_TYPE_MISSION))  # not the partner
    assert server.upload is not None
    _, events = client.send(MAV.mission_ack_encode(1, 1, m.OPERATION_CANCELLED, MISSION_TYPE_MISSION))
    assert server.upload is None and isinstance(events[0], m.Refused)
    assert server.items == ()  # nothing installed


def test_an_item_with_no_upload_in_progress_is_answered_not_dropped():
    server = m.MissionServer(ORIGIN, envelope=lambda: ENVELOPE)
    client = Client(server)
    item = five()[0].to_msg(MAV, (1, 1), 0)
    replies, _ = client.send(item)
    assert ack_of(replies) == [("MISSION_ACK", m.ERROR)] and server.items == ()
    # an item from another party during an upload: DENIED, and the upload goes on
    client.send(MAV.mission_count_encode(1, 1, 2, MISSION_TYPE_MISSION))
    replies, _ = Client(server, src=(255, GCS_COMPID)).send(item)
    assert ack_of(replies) == [("MISSION_ACK", m.DENIED)] and server.upload.partner == MAVSDK
    # a fence item during the mission upload: no fence upload in progress
    fence = MAV.mission_item_int_encode(1, 1, 0, 0, NAV_WAYPOINT, 0, 1, 0, 0, 0, 0, 0, 0, 0, MISSION_TYPE_FENCE)
    assert ack_of(client.send(fence)[0]) == [("MISSION_ACK", m.ERROR)] and server.upload is not None


def test_the_last_item_again_after_the_final_ack_gets_the_same_ack():
    server = m.MissionServer(ORIGIN, envelope=lambda: ENVELOPE)
    client = Client(server)
    items = five()
    assert client.upload(items)[0] == [("MISSION_ACK", m.ACCEPTED)]
    replies, events = client.send(items[4].to_msg(MAV, (1, 1), 4))  # our ACK was lost: the client re-sends
    assert ack_of(replies) == [("MISSION_ACK", m.ACCEPTED)] and events == []
    assert ack_of(client.send(items[2].to_msg(MAV, (1, 1), 2))[0]) == [("MISSION_ACK", m.ERROR)]


def test_silence_is_timed_out_per_partner_and_frees_the_upload_for_another():
    server = m.MissionServer(ORIGIN, envelope=lambda: ENVELOPE)
    client = Client(server)
    client.send(MAV.mission_count_encode(1, 1, 2, MISSION_TYPE_MISSION))
    now, resent, final = client.now, [], []
    while server.upload is not None:
        now += m.ITEM_TIMEOUT_S
        replies, _ = server.tick(now)
        resent += [r.fields["target_system"] for r in replies if r.name == "MISSION_REQUEST_INT"]
        final += ack_of(replies)
    assert resent == [MAVSDK[0]] * m.MAX_RETRIES and final == [("MISSION_ACK", m.OPERATION_CANCELLED)]
    other = Client(server, src=(255, GCS_COMPID))
    other.now = now
    assert other.upload(five())[0] == [("MISSION_ACK", m.ACCEPTED)]


def test_partial_transfers_are_refused_as_unsupported():
    server = m.MissionServer(ORIGIN, envelope=lambda: ENVELOPE)
    client = Client(server)
    for request in (MAV.mission_request_partial_list_encode(1, 1, 0, 2, MISSION_TYPE_MISSION),
                    MAV.mission_write_partial_list_encode(1, 1, 0, 2, MISSION_TYPE_MISSION)):  # fmt: skip
        assert ack_of(client.send(request)[0]) == [("MISSION_ACK", m.UNSUPPORTED)]
