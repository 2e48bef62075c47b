"""Missions and boundary updates: the pure cores (waypoint trajectory, mission protocol state
machine) and the autopilot flying them over MAVLink against the lockstep simulator."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from autopilot.services import mission as m
from autopilot.services.reference_table import INVERTED, References
from autopilot.services.waypoints import Leg, Limits, MissionRun, Profile
from gcs import MissionItem, Refused, Vehicle
from gcs.transport import BusTransport
from helisitl.protocol import dialect
from helisitl.protocol.constants import (
    GCS_COMPID,
    GCS_SYSID,
    MISSION_TYPE_ALL,
    MISSION_TYPE_FENCE,
    MISSION_TYPE_MISSION,
    MISSION_TYPE_RALLY,
)
from helisitl.run import scenario

ORIGIN = (47.397742, 8.545594, 488.0)
HOVER_ENVELOPE = [(-50.0, 50.0), (-50.0, 50.0), (-60.0, 0.0)]


# -- waypoint trajectory ----------------------------------------------------------------------
def _fly(legs, t_end, limits, dt=0.001):
    """Follow the desired trajectory exactly (a perfect vehicle); positions, yaws, events."""
    run = MissionRun(legs, limits)
    events = [(0.0, e) for e in run.start(0.0, (0.0, 0.0, -10.0), 0.0)]
    out, pos = [], (0.0, 0.0, -10.0)
    for k in range(int(t_end / dt)):
        t = k * dt
        desired, evs = run.desired(t, pos, (-50, -50, -60), (50, 50, 0), 0.1)
        pos = desired[:3]
        out.append(desired)
        events += [(t, e) for e in evs]
    return np.array(out), events


def test_waypoint_trajectory_is_smooth_and_within_the_speed_and_acceleration_limits():
    legs = [Leg(0, (20.0, 0.0, -10.0), hold_s=2.0), Leg(1, (20.0, 3.0, -14.0), yaw=math.radians(90)),
            Leg(2, (0.0, 0.0, -10.0), speed=1.5)]  # fmt: skip
    dt = 0.001
    path, events = _fly(legs, 60.0, Limits(speed=3.0, accel=1.0), dt)
    v = np.diff(path[:, :3], axis=0) / dt
    a = np.diff(v, axis=0) / dt
    jerk = np.diff(a, axis=0) / dt
    assert np.linalg.norm(v, axis=1).max() <= 3.0 + 1e-6
    assert np.linalg.norm(a, axis=1).max() <= 1.0 + 1e-3
    # continuous through the second derivative: the acceleration never jumps (bounded jerk)
    assert np.abs(jerk).max() < 2.0
    assert np.abs(np.diff(path[:, 3])).max() / dt <= math.radians(30) + 1e-6
    reached = [e.seq for _, e in events if e.kind == "reached"]
    assert reached == [0, 1, 2]
    t_reached = {e.seq: t for t, e in events if e.kind == "reached"}
    t_current = {e.seq: t for t, e in events if e.kind == "current"}
    assert t_current[1] - t_reached[0] == pytest.approx(2.0, abs=0.002)  # the hold time
    assert path[-1, :3] == pytest.approx([0.0, 0.0, -10.0])
    assert path[-1, 3] == pytest.approx(math.radians(90))  # the last yaw is kept


def test_profile_of_a_short_leg_never_reaches_cruise_speed():
    p = Profile.plan(2.0, 3.0, 1.0)
    assert p.v == pytest.approx(1.0)  # sqrt(a L / 2)
    assert p.at(p.duration)[0] == pytest.approx(2.0)
    assert p.at(p.duration / 2)[1] == pytest.approx(1.0)


def test_a_leg_counts_as_reached_at_the_spa_clamped_point():
    run = MissionRun([Leg(0, (0.0, 0.0, 0.0), is_land=True)])  # land: Z = 0 lies on the Z upper bound
    run.start(0.0, (0.0, 0.0, -10.0), 0.0)
    # the SPA keeps Z at or above up - 0.1 (up - low) = -6 m, so the vehicle stops there
    _, events = run.desired(1000.0, (0.0, 0.0, -6.0), (-50, -50, -60), (50, 50, 0), 0.1)
    assert [e.kind for e in events] == ["reached", "complete"]


# -- mission items and the protocol -----------------------------------------------------------
MAV = dialect.new_mav(GCS_SYSID, GCS_COMPID)


def _msg(encoded, src=(GCS_SYSID, GCS_COMPID)):
    """An encoded message as the autopilot would receive it (with its source ids)."""
    raw = MAV.decode(bytearray(encoded.pack(dialect.new_mav(*src))))
    return raw


def _upload(server, items, local_scale=m.SPEC_SCALE, now=0.0):
    """Run an upload through the server; the last MISSION_ACK result and the events."""
    replies, events = server.handle(_msg(MAV.mission_count_encode(1, 1, len(items), MISSION_TYPE_MISSION)), now)
    for _ in range(len(items) + 1):
        request = replies[-1]
        if request.name == "MISSION_ACK":
            return request.fields["type"], events
        assert request.name == "MISSION_REQUEST_INT"
        seq = request.fields["seq"]
        replies, events = server.handle(_msg(items[seq].to_msg(MAV, (1, 1), seq, local_scale)), now)
    return replies[-1].fields["type"], events


def _server():
    return m.MissionServer(ORIGIN, envelope=lambda: HOVER_ENVELOPE)


FOUR = [MissionItem.waypoint(3, 0, -10, hold=1), MissionItem.waypoint(3, 3, -12, yaw=90),
        MissionItem.speed(2.0), MissionItem.waypoint(0, 3, -10, radius=0.75)]  # fmt: skip


def test_upload_then_download_gives_the_same_items():
    server = _server()
    result, events = _upload(server, FOUR)
    assert result == m.ACCEPTED and isinstance(events[-1], m.Installed)
    back = []
    for seq in range(len(server.items)):
        (reply,), _ = server.handle(_msg(MAV.mission_request_int_encode(1, 1, seq, MISSION_TYPE_MISSION)), 0.0)
        assert reply.name == "MISSION_ITEM_INT"
        back.append(MissionItem.from_msg(SimpleNamespace(get_type=lambda: "MISSION_ITEM_INT", **reply.fields)))
    assert back == FOUR
    assert [leg.seq for leg in server.legs] == [0, 1, 3]  # DO_CHANGE_SPEED is no leg
    assert server.legs[2].speed == 2.0 and server.legs[0].target == (3.0, 0.0, -10.0)


@pytest.mark.parametrize("bad, code", [
    (MissionItem.waypoint(3, 0, math.nan), m.INVALID_PARAM7),
    (MissionItem.waypoint(3, 0, -10, hold=math.nan), m.INVALID_PARAM1),
    (MissionItem.waypoint(3, 0, -10, hold=-1), m.INVALID_PARAM1),
    (MissionItem(command=31000), m.UNSUPPORTED),
    (MissionItem(frame=8, x=1, z=-10), m.UNSUPPORTED_FRAME),  # MAV_FRAME_BODY_NED
    (MissionItem.waypoint(3, 0, -70), m.INVALID_PARAM7),  # below every Z bound
    (MissionItem.speed(-5), m.INVALID_PARAM2),
])  # fmt: skip
def test_a_bad_item_is_refused_with_its_result_and_the_old_mission_stays(bad, code):
    server = _server()
    assert _upload(server, FOUR)[0] == m.ACCEPTED
    old = server.items
    result, events = _upload(server, [FOUR[0], bad, FOUR[1]])
    assert result == code
    assert isinstance(events[-1], m.Refused)
    assert server.items == old and len(server.legs) == 3


def test_mavproxy_local_scaling_by_1e7_is_detected_and_read_back_unchanged():
    server = _server()
    result, _ = _upload(server, FOUR, local_scale=m.MAVPROXY_SCALE)  # 3 m sent as 30,000,000
    assert result == m.ACCEPTED
    assert server.scale_used == m.MAVPROXY_SCALE
    assert server.legs[0].target == (3.0, 0.0, -10.0)
    assert server.items[0].x == 30_000_000  # stored as received: a download returns the same numbers
    spec = _server()
    _upload(spec, FOUR, local_scale=m.SPEC_SCALE)
    assert spec.scale_used == m.SPEC_SCALE and spec.legs[0].target == (3.0, 0.0, -10.0)
    # a spec sender's waypoint 500 m out is refused, not read as 5 cm at 1e7
    assert _upload(spec, [MissionItem.waypoint(500, 0, -10)])[0] == m.INVALID_PARAM5_X
    fixed = m.MissionServer(ORIGIN, envelope=lambda: HOVER_ENVELOPE, local_scale=m.SPEC_SCALE)
    assert _upload(fixed, FOUR, local_scale=m.MAVPROXY_SCALE)[0] == m.INVALID_PARAM5_X


def test_global_items_are_converted_with_the_origin():
    lat0, lon0, _ = ORIGIN
    north = math.degrees(10.0 / m.EARTH_RADIUS)
    east = math.degrees(5.0 / (m.EARTH_RADIUS * math.cos(math.radians(lat0))))
    item = MissionItem.waypoint(lat0 + north, lon0 + east, 12.0, frame=m.FRAME_GLOBAL_RELATIVE_ALT_INT)
    server = _server()
    assert _upload(server, [item])[0] == m.ACCEPTED
    assert server.legs[0].target == pytest.approx((10.0, 5.0, -12.0), abs=0.02)  # 1e-7 deg ~ 1 cm


def test_out_of_order_items_are_re_requested_and_silence_cancels_the_upload():
    server = _server()
    (req,), _ = server.handle(_msg(MAV.mission_count_encode(1, 1, 2, MISSION_TYPE_MISSION)), 0.0)
    (again,), _ = server.handle(_msg(FOUR[1].to_msg(MAV, (1, 1), 1)), 0.1)
    assert again.name == "MISSION_REQUEST_INT" and again.fields["seq"] == 0
    resent = 0
    now = 0.1
    while True:
        now += m.ITEM_TIMEOUT_S
        replies, events = server.tick(now)
        if replies[0].name == "MISSION_ACK":
            break
        resent += 1
    assert resent == m.MAX_RETRIES
    assert replies[0].fields["type"] == m.OPERATION_CANCELLED and server.upload is None


def test_set_current_and_clear():
    server = _server()
    _upload(server, FOUR)
    _, events = server.handle(_msg(MAV.mission_set_current_encode(1, 1, 3)), 0.0)
    assert events == [m.SetCurrent(3)]
    _, events = server.handle(_msg(MAV.mission_set_current_encode(1, 1, 9)), 0.0)
    assert isinstance(events[0], m.Refused) and events[0].result == m.INVALID_SEQUENCE
    (ack,), events = server.handle(_msg(MAV.mission_clear_all_encode(1, 1, MISSION_TYPE_MISSION)), 0.0)
    assert ack.fields["type"] == m.ACCEPTED and server.items == () and events[0].items == ()


@pytest.mark.parametrize("mission_type", [4, 99, 254])  # no MAV_MISSION_TYPE (FENCE 1, RALLY 2, ALL 255)
def test_clear_all_of_an_unknown_mission_type_is_refused_and_changes_nothing(mission_type):
    # main acked it ACCEPTED, and cancelled the sender's upload in progress
    assert mission_type not in (MISSION_TYPE_MISSION, MISSION_TYPE_FENCE, MISSION_TYPE_RALLY, MISSION_TYPE_ALL)
    server = _server()
    _upload(server, FOUR)
    mission = server.items
    (ack,), events = server.handle(_msg(MAV.mission_clear_all_encode(1, 1, mission_type)), 0.0)
    assert (
        ack.name == "MISSION_ACK" and ack.fields["type"] == m.UNSUPPORTED and ack.fields["mission_type"] == mission_type
    )
    assert events == [] and server.items == mission
    # an upload in progress goes on too
    (request,), _ = server.handle(_msg(MAV.mission_count_encode(1, 1, 2, MISSION_TYPE_MISSION)), 0.0)
    assert request.name == "MISSION_REQUEST_INT" and request.fields["seq"] == 0
    server.handle(_msg(MAV.mission_clear_all_encode(1, 1, mission_type)), 0.0)
    assert server.upload is not None and server.items == mission


def test_fence_and_rally_plans_are_empty_and_refused():
    server = _server()
    (count,), _ = server.handle(_msg(MAV.mission_request_list_encode(1, 1, MISSION_TYPE_FENCE)), 0.0)
    assert count.name == "MISSION_COUNT" and count.fields["count"] == 0
    assert count.fields["mission_type"] == MISSION_TYPE_FENCE
    (ack,), _ = server.handle(_msg(MAV.mission_count_encode(1, 1, 3, MISSION_TYPE_RALLY)), 0.0)
    assert ack.fields["type"] == m.UNSUPPORTED


def test_mission_envelope_counts_pending_boundaries():
    sc = scenario.load("hover")
    refs = References.from_table(sc.reference_table())
    zeros = [0.0] * 3
    assert refs.propose_boundary(0, (-80.0, 0, zeros, zeros, zeros), (10.0, 0, zeros, zeros, zeros), 5_000_000, 0) == 0
    assert refs.position_envelope(0)[0] == (-80.0, 50.0)
    assert refs.propose_boundary(0, (10.0, 0, zeros, zeros, zeros), (5.0, 0, zeros, zeros, zeros), 0, 0) == INVERTED


# -- the autopilot flying over MAVLink -------------------------------------------------------
@pytest.fixture(scope="module")
def flying(module_sitl):
    """Autopilot and lockstep simulator on the hover scenario, hovering at (0, 0, -10)."""
    s = module_sitl
    with s.bus() as bus:
        try:
            s.start("autopilot.process", "--scenario", "hover", "--scenario-trajectory")
            vehicle = Vehicle(BusTransport(bus, extra=("HELI_CTRL_POS",)), wall_factor=6.0)
            vehicle.wait_heartbeat(60)
            vehicle.action.arm()
            vehicle.action.set_mode("trajectory")
            # paced at 2x: the loop alone runs the hover at ~30x, so 400 s used to end before the module did and
            # timeouts in simulated time became a fraction of a wall second under load
            s.start("simulator.process", "--scenario", "hover", "--duration", "3600", "--speed", "2")
            # the hover scenario's climb overshoots to ~35 m and settles at 10 m after ~12 s
            vehicle.wait_until(lambda v: math.dist(v.telemetry.position(), (0, 0, -10)) < 0.2
                               and v.time() > 10, timeout_sim=40, what="hover at 10 m")  # fmt: skip
            yield vehicle
        finally:
            s.close()


@pytest.mark.timeout(240)
def test_four_waypoint_mission_uploads_downloads_identical_and_flies_in_order(flying):
    v = flying
    square = [MissionItem.waypoint(2, 0, -10), MissionItem.waypoint(2, 2, -10, hold=0.5),
              MissionItem.waypoint(0, 2, -11, yaw=20), MissionItem.waypoint(0, 0, -10, radius=0.3)]  # fmt: skip
    v.mission.upload(square)
    assert v.mission.download() == square
    v.reached.clear()
    v.action.set_mode("mission")
    v.mission.wait_complete(timeout_sim=60)
    assert v.reached == [0, 1, 2, 3]
    assert v.mission.progress()[2] == 5  # MISSION_STATE_COMPLETE
    v.sleep(3.0)  # then it holds the last point
    assert math.dist(v.telemetry.position(), (0.0, 0.0, -10.0)) < 0.25


@pytest.mark.timeout(240)
def test_a_mission_with_a_nan_item_is_refused_and_the_old_mission_kept(flying):
    v = flying
    kept = [MissionItem.waypoint(1, 0, -10), MissionItem.waypoint(0, 0, -10)]
    v.mission.upload(kept)
    with pytest.raises(Refused) as exc:
        v.mission.upload([MissionItem.waypoint(1, 1, -10), MissionItem.waypoint(2, 0, -10, hold=math.nan)])
    assert exc.value.code == m.INVALID_PARAM1
    with pytest.raises(Refused) as exc:
        v.mission.upload([MissionItem.waypoint(1, 1, -10), MissionItem.waypoint(2, 0, math.nan)])
    assert exc.value.code == m.INVALID_PARAM7 and "MAV_MISSION_INVALID_PARAM7" in str(exc.value)
    assert v.mission.download() == kept


@pytest.mark.timeout(240)
def test_boundary_update_mid_flight_is_honoured_and_an_invalid_one_refused(flying):
    v = flying
    v.action.set_mode("hold")
    v.sleep(1.0)
    before = v.boundaries.get("X")["X"]
    with pytest.raises(Refused) as exc:
        v.boundaries.set("X", lower="14", upper="3")  # lower above upper
    assert exc.value.code == INVERTED
    assert v.boundaries.get("X")["X"] == before  # the old bounds are still in force
    # close the X boundary in on the vehicle (hovering at X = 0): from 1 s ahead, X in [2, 8]
    at = v.time() + 1.0
    v.boundaries.set("X", lower="2 + 0.2*sin(0.5*t)", upper="8", at=at)
    assert v.boundaries.get("X")["X"] == before  # not yet active
    v.wait_until(lambda x: x.time() >= at + 0.1, timeout_sim=5)
    lower, upper = v.boundaries.get("X")["X"]
    assert lower.c == 2.0 and upper.c == 8.0
    v.wait_until(lambda x: x.time() >= at + 8.0, timeout_sim=12)  # activation plus the DSC settling
    end = v.time() + 4.0
    inside = []
    while v.time() < end:
        v.pump()
        x = v.telemetry.position()[0]
        inside.append(lower(v.time()) < x < upper(v.time()))
    assert inside and all(inside)
    v.boundaries.set("X", lower="-50", upper="50")
