"""The live view: the feed and scene without a bus (fast), then ``heli-gcs live`` during a lockstep run and
``heli-log replay --live`` on its log, each spoken to by a Foxglove WebSocket client (``foxglove.sdk.v1``)."""

import json
import subprocess
import sys
import time

import pytest

from helisitl.protocol import dialect
from helisitl.protocol.constants import AUTOPILOT_COMPID, HELI_RESULT_ACCEPTED, HELI_RESULT_INVERTED, SIM_COMPID
from helisitl.transport import bus as busmod
from helisitl.transport.live import topics
from helisitl.transport.live.feed import LiveFeed, parse_rate
from helisitl.transport.live.scene import Scene
from helisitl.transport.live.server import check_exposure, parse_address

WELL_KNOWN = {"/scene/pose": "foxglove.PoseInFrame", "/scene/trail": "foxglove.PosesInFrame",
              "/scene/objects": "foxglove.SceneUpdate", "/scene/tf": "foxglove.FrameTransform"}  # fmt: skip


def problems(value, schema, where="$") -> list[str]:
    """What in ``value`` breaks the JSON Schema ``schema`` (the subset the dialect and the scene use)."""
    kind = schema.get("type")
    checks = {"object": dict, "array": list, "string": str, "boolean": bool, "integer": int, "number": (int, float)}
    if kind and (not isinstance(value, checks[kind]) or (kind in ("integer", "number") and isinstance(value, bool))):
        return [f"{where}: {value!r} is not {kind}"]
    out = []
    if kind == "object":
        out += [f"{where}.{k}: missing" for k in schema.get("required", ()) if k not in value]
        for k, sub in schema.get("properties", {}).items():
            if k in value:
                out += problems(value[k], sub, f"{where}.{k}")
    if kind == "array":
        if not schema.get("minItems", 0) <= len(value) <= schema.get("maxItems", len(value)):
            out.append(f"{where}: {len(value)} items")
        for i, item in enumerate(value):
            out += problems(item, schema.get("items", {}), f"{where}[{i}]")
    return out


# -- fast: the feed, the scene, the address rules ----------------------------------------------------------


def _mav(sysid, compid):
    return dialect.load().MAVLink(None, srcSystem=sysid, srcComponent=compid)


def _key(sysid, compid, name):
    return f"heli/r/{sysid}/{compid}/mav/{name}"


def _fly_feed(feed, speed, seconds=2.0):
    """``seconds`` of simulated time at 1 kHz (ODOMETRY each step, SYSTEM_TIME every 20, a STATUSTEXT every 100)
    with the wall clock at ``speed`` times it, flushed as the live process does; then one last flush."""
    sim, ap = _mav(1, SIM_COMPID), _mav(1, AUTOPILOT_COMPID)
    published = []
    q = [1.0, 0.0, 0.0, 0.0]
    for k in range(round(seconds * 1000)):
        t_us = k * 1000
        if k % 20 == 0:
            published += feed.sample(_key(1, SIM_COMPID, "SYSTEM_TIME"),
                                     sim.system_time_encode(t_us, t_us // 1000).pack(sim))  # fmt: skip
        odo = sim.odometry_encode(t_us, 1, 12, 1.0, 2.0, -10.0, q, 0, 0, 0, 0, 0, 0, [float("nan")] * 21,
                                  [float("nan")] * 21, 0, 0, 0)  # fmt: skip
        published += feed.sample(_key(1, SIM_COMPID, "ODOMETRY"), odo.pack(sim))
        if k % 100 == 0:
            published += feed.sample(_key(1, AUTOPILOT_COMPID, "STATUSTEXT"),
                                     ap.statustext_encode(6, f"event {k}".encode()).pack(ap))  # fmt: skip
        now = round(t_us * 1000 / speed)
        if feed.due(now):
            published += feed.flush(now)
    published += feed.flush(round(seconds * 1e9 / speed) + 10**9)
    by_topic = {}
    for p in published:
        by_topic.setdefault(p.topic, []).append(p)
    return published, by_topic


@pytest.mark.parametrize("speed", [2.0, 20.0])
def test_feed_serves_each_stream_at_the_wall_rate_its_newest_message_and_every_event(speed):
    feed = LiveFeed(rate_hz=10.0)
    published, by_topic = _fly_feed(feed, speed)
    wall_s = 2.0 / speed
    odo = by_topic["/mav/1/220/ODOMETRY"]
    # 10 a wall second at any speed-up (one per flush, and the last flush's), of 2000 frames
    assert len(odo) == round(10 * wall_s) + 1 and feed.stats.decimated >= 2000 - len(odo)
    assert odo[-1].log_ns == 1_999_000_000  # the newest, at its own stamp: the view ends where the run is
    assert [p.log_ns for p in odo] == sorted(p.log_ns for p in odo)
    assert len(by_topic["/mav/1/1/STATUSTEXT"]) == 20  # every event, as it came
    assert [json.loads(p.data)["text"] for p in by_topic["/mav/1/1/STATUSTEXT"]][:2] == ["event 0", "event 100"]
    assert feed.clock_ns == 1_980_000_000  # the simulator's SYSTEM_TIME, nothing else
    assert len(by_topic["/scene/trail"]) <= 4 * wall_s + 2  # the whole line, a few times a wall second
    assert len(by_topic["/scene/pose"]) == len(odo)
    for p in published:
        assert not problems(json.loads(p.data), p.schema), p.topic
    assert {p.schema_name for p in published if p.topic in WELL_KNOWN} >= {"foxglove.PoseInFrame"}


def test_feed_at_rate_all_serves_every_message_as_it_comes():
    feed = LiveFeed(rate_hz=parse_rate("all"))
    _published, by_topic = _fly_feed(feed, 20.0, seconds=0.5)
    assert len(by_topic["/mav/1/220/ODOMETRY"]) == 500 and feed.stats.decimated == 0
    assert len(by_topic["/scene/pose"]) == 5  # the scene's own rate: 10 a simulated second
    assert feed.due(0) and feed.flush(0) == []


def test_the_display_rate_is_hz_or_all():
    assert parse_rate("60") == 60.0 and parse_rate("all") is None and parse_rate("0") is None
    for bad in ("-5", "fast", "nan"):
        with pytest.raises(ValueError, match="Hz"):
            parse_rate(bad)


def test_a_bad_frame_held_for_display_is_refused_when_served_and_the_next_good_one_is():
    feed = LiveFeed(rate_hz=10.0)
    sim = _mav(1, SIM_COMPID)
    good = [sim.attitude_encode(ms, 0.1, 0.2, 0.3, 0, 0, 0).pack(sim) for ms in (10, 20, 30)]
    assert feed.sample(_key(1, SIM_COMPID, "ATTITUDE"), good[0]) == []  # periodic: held
    broken = bytearray(good[1])
    broken[-1] ^= 0xFF  # its CRC
    feed.sample(_key(1, SIM_COMPID, "ATTITUDE"), bytes(broken))  # replaces the held one
    assert feed.flush(0) == [] and feed.stats.bad == 1 and feed.counters.bad_crc == 1
    feed.sample(_key(1, SIM_COMPID, "ATTITUDE"), good[2])
    assert feed.flush(50_000_000) == []  # not due yet
    (served,) = feed.flush(100_000_000)
    assert json.loads(served.data)["time_boot_ms"] == 30 and feed.clock_ns is None
    # a broken frame the scene would take (the first ODOMETRY) and a broken clock: refused at once, nothing moved
    for name, frame in (("ODOMETRY", sim.odometry_encode(5000, 1, 12, 1.0, 2.0, -10.0, [1.0, 0, 0, 0], 0, 0, 0, 0, 0,
                                                          0, [0.0] * 21, [0.0] * 21, 0, 0, 0).pack(sim)),
                        ("SYSTEM_TIME", sim.system_time_encode(5000, 5).pack(sim))):  # fmt: skip
        broken = bytearray(frame)
        broken[-2] ^= 0xFF
        assert feed.sample(_key(1, SIM_COMPID, name), bytes(broken)) == []
    assert feed.stats.bad == 3 and feed.clock_ns is None and not feed.scene.trail
    assert feed.flush(200_000_000) == []


def test_feed_counts_junk_and_changes_nothing():
    feed = LiveFeed()
    assert feed.sample(_key(1, 1, "HEARTBEAT"), b"\xfd\x09junk") == []
    assert feed.sample("heli/r/not/a/key", b"x") == []
    assert feed.stats.bad == 2 and feed.clock_ns is None


def test_scene_box_follows_the_bounds_and_mission_traffic_gives_waypoints():
    scene = Scene(rate_hz=1000.0)
    ctrl = {"bound_low": [0.0, -5.0, -20.0], "bound_up": [10.0, 5.0, -2.0], "pos_r": [1, 2, -10], "pos_d": [1, 2, -9]}
    out = scene.note("HELI_CTRL_POS", (1, 1), ctrl, 1_000_000)
    assert out[0].topic == "/scene/objects"
    body = json.loads(out[0].data)
    box = next(e for e in body["entities"] if e["id"] == "bounds")["cubes"][0]
    assert box["pose"]["position"] == {"x": 5.0, "y": 0.0, "z": -11.0} and box["size"] == {"x": 10, "y": 10, "z": 18}
    scene.note("MISSION_COUNT", (255, 190), {"count": 2, "mission_type": 0}, 0)
    for seq in range(2):
        scene.note("MISSION_ITEM_INT", (255, 190), {"seq": seq, "frame": 1, "x": seq * 100000, "y": 0, "z": -10.0,
                                                     "mission_type": 0}, 0)  # fmt: skip
    assert scene.waypoints == [(0.0, 0.0, -10.0), (10.0, 0.0, -10.0)]
    assert not problems(body, topics.SCENE_UPDATE)
    scene.set_waypoints([(1, 2, -3), (float("nan"), 0, 0), (4, 5)])  # a download: the bad points dropped
    assert scene.waypoints == [(1.0, 2.0, -3.0)]


def test_scene_trail_is_its_last_poses_oldest_first_and_valid():
    scene = Scene(rate_hz=1000.0, trail=50)
    for k in range(80):
        out = scene.note("ODOMETRY", (1, SIM_COMPID), {"x": k * 0.1, "y": 2.0, "z": -10.0, "q": [1.0, 0, 0, 0]},
                         k * 1_000_000)  # fmt: skip
    trail = json.loads(next(p for p in out if p.topic == "/scene/trail").data)
    assert [p["position"]["x"] for p in trail["poses"]] == pytest.approx([k * 0.1 for k in range(30, 80)])
    assert trail["timestamp"] == {"sec": 0, "nsec": 79_000_000} and trail["frame_id"] == "ned"
    assert not problems(trail, topics.POSES_IN_FRAME)


def test_the_server_stays_on_loopback_unless_asked():
    assert parse_address("8765") == ("127.0.0.1", 8765)
    assert parse_address("0.0.0.0:9000") == ("0.0.0.0", 9000)
    with pytest.raises(ValueError, match="HOST:"):
        parse_address("nope")
    check_exposure("127.0.0.1", False)
    with pytest.raises(ValueError, match="--live-insecure"):
        check_exposure("0.0.0.0", False)
    check_exposure("0.0.0.0", True)


# -- slow: a lockstep run served live, then its log replayed ------------------------------------------------


def _wait(predicate, what, timeout=90.0):
    deadline = time.monotonic() + timeout
    while not (value := predicate()):
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)
    return value


def _client(url):
    from helisitl.transport.live.client import LiveClient

    def attempt():
        try:
            return LiveClient(url)
        except OSError:
            return None

    return _wait(attempt, f"the live server at {url}")


def _sim_advance(client, seconds):
    """Wait for the server time to move ``seconds`` of simulated time."""
    t0 = _wait(client.latest_time, "server time")
    _wait(lambda: client.latest_time() - t0 >= seconds * 1e9, f"{seconds} s of server time", timeout=60 + 10 * seconds)


def _mission():
    from gcs import MissionItem

    return [MissionItem.waypoint(3.0, 0.0, -10.0), MissionItem.waypoint(3.0, 3.0, -10.0)]


MISSION = _mission()


@pytest.fixture(scope="module")
def live_run(module_sitl, tmp_path_factory):
    """A hovering lockstep run with a recorder, and ``heli-gcs live --live-control`` on its bus."""
    from gcs import Vehicle
    from gcs.transport import BusTransport
    from helisitl.logs.recorder import start_recorder

    s = module_sitl
    log = tmp_path_factory.mktemp("live") / "run.mcap"
    port = busmod.free_tcp_port()
    with s.bus(sysid=250) as bus:
        recorder = start_recorder(bus, log)
        try:
            s.start("autopilot.process", "--scenario", "hover", "--scenario-trajectory")
            v = Vehicle(BusTransport(bus), wall_factor=6.0)
            v.wait_heartbeat(60)
            v.mission.upload(MISSION)  # before the view starts: it downloads it
            v.action.arm()
            v.action.set_mode("trajectory")
            s.start("simulator.process", "--scenario", "hover", "--duration", "3600", "--speed", "2")
            s.start("gcs.live.process", "--live", f"127.0.0.1:{port}", "--live-control", "--live-rate", "20")
            v.wait_until(lambda x: x.time() is not None and x.time() > 2.0, timeout_sim=30, what="clock")
            yield f"ws://127.0.0.1:{port}", v, log, recorder
        finally:
            s.close()
            recorder.stop()


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_live_channels_time_scene_services_and_parameters(live_run):
    url, v, log, recorder = live_run
    client = _client(url)
    try:
        assert client.ws.subprotocol == "foxglove.sdk.v1"
        assert {"time", "services", "parameters"} <= set(client.server_info["capabilities"])
        _wait(lambda: {"/mav/1/220/ODOMETRY", "/mav/1/1/HEARTBEAT", *WELL_KNOWN} <= {c["topic"] for c in
                                                                                      client.channels.values()},
              "the run's channels advertised")  # fmt: skip
        client.subscribe()
        _sim_advance(client, 3.0)
        client.subscribe()  # channels advertised meanwhile
        _sim_advance(client, 2.0)
        checked = 0
        for channel in list(client.channels.values()):
            schema = json.loads(channel["schema"])
            for _t, payload in list(client.messages[channel["topic"]]):
                assert not problems(json.loads(payload), schema), channel["topic"]
                checked += 1
        assert checked > 100
        for topic, name in WELL_KNOWN.items():
            channel = next(c for c in client.channels.values() if c["topic"] == topic)
            assert channel["schemaName"] == name and channel["encoding"] == "json"
            assert client.messages[topic], topic
        pose = json.loads(client.messages["/scene/pose"][-1][1])
        assert set(pose["pose"]["orientation"]) == {"x", "y", "z", "w"} and pose["frame_id"] == "ned"
        # server time is simulated time: the simulator's SYSTEM_TIME, published at its own stamp
        stamp_ns, payload = client.messages["/mav/1/220/SYSTEM_TIME"][-1]
        assert stamp_ns == json.loads(payload)["time_unix_usec"] * 1000
        times = [t for _w, t in client.times]
        assert times == sorted(times) and times[-1] - times[0] > 3e9
        v.pump()  # the test's own reading of the same clock, now
        assert abs(client.latest_time() - v.sim_us * 1000) < 2e9

        # steering: the autopilot's answers come back, valid and refused
        x = v.telemetry.position()[0]
        kind, answer = client.call("set_boundary", {"axis": "X", "lower": f"{x - 30:.1f}", "upper": f"{x + 30:.1f}"})
        assert (kind, answer) == ("ok", {"accepted": True})
        kind, answer = client.call("set_boundary", {"axis": "X", "lower": f"{x + 30:.1f}", "upper": f"{x - 30:.1f}"})
        assert kind == "ok" and answer["accepted"] is False and answer["result"] == HELI_RESULT_INVERTED
        kind, answer = client.call("set_boundary", {"axis": "nope", "lower": "0", "upper": "1"})
        assert kind == "failed" and "unknown axis" in answer
        gains = client.get_parameters(["H11"])
        assert isinstance(gains.get("H11"), float)
        wanted = round(gains["H11"] * 1.05, 3)
        assert client.set_parameters({"H11": wanted})["H11"] == pytest.approx(wanted, rel=1e-6)
        _sim_advance(client, 1.5)  # the recorder flushes once a wall second
    finally:
        client.close()
    from helisitl.logs.logstream import read_messages

    acks = [d for topic, _t, d in read_messages(log, topics=("/mav/1/1/HELI_BOUNDARY_ACK",))]
    assert [a["result"] for a in acks if a["axis"] == 0][-2:] == [HELI_RESULT_ACCEPTED, HELI_RESULT_INVERTED]
    values = [d for _topic, _t, d in read_messages(log, topics=("/mav/1/1/PARAM_VALUE",)) if d["param_id"] == "H11"]
    assert values[-1]["param_value"] == pytest.approx(wanted, rel=1e-6)


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_mission_loaded_before_the_view_started_is_in_its_scene(live_run):
    url = live_run[0]
    client = _client(url)
    try:
        _wait(lambda: any(c["topic"] == "/scene/objects" for c in client.channels.values()), "/scene/objects")
        client.subscribe(["/scene/objects"])

        def waypoints():
            for _t, payload in reversed(client.messages["/scene/objects"]):
                entity = next((e for e in json.loads(payload)["entities"] if e["id"] == "waypoints"), None)
                if entity is not None:
                    return [(b["pose"]["position"]["x"], b["pose"]["position"]["y"], b["pose"]["position"]["z"])
                            for b in entity["spheres"]]  # fmt: skip
            return None

        assert _wait(waypoints, "the waypoints in the scene") == [(it.x, it.y, it.z) for it in MISSION]
    finally:
        client.close()


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_replay_live_play_pause_and_seek_move_the_time(live_run, tmp_path):
    from helisitl.transport.live.client import PAUSE, PLAY

    _url, _v, log, recorder = live_run
    recorder.stop()  # a finished log
    port = busmod.free_tcp_port()
    proc = subprocess.Popen([sys.executable, "-m", "helisitl.logs.logcli", "replay", str(log), "--live", str(port)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)  # fmt: skip
    try:
        client = _client(f"ws://127.0.0.1:{port}")
        try:
            _wait(lambda: client.server_info, "serverInfo")
            assert "playbackControl" in client.server_info["capabilities"]
            _wait(lambda: client.channels, "channels advertised")
            start = client.server_info.get("playbackTimeRange", [None])[0] if "playbackTimeRange" in \
                client.server_info else None  # fmt: skip
            client.control_playback(PLAY, speed=2.0)
            _wait(lambda: client.playback and client.playback[-1][0] == "playing", "playing")
            client.subscribe()
            time.sleep(0.5)
            client.subscribe()
            playing_at = client.latest_time()
            time.sleep(1.0)
            assert client.latest_time() - playing_at > 1e9  # about 2 s of log time a wall second
            client.control_playback(PAUSE)
            _wait(lambda: client.playback[-1][0] == "paused", "paused")
            time.sleep(0.3)
            paused_at = client.latest_time()
            time.sleep(1.0)
            assert client.latest_time() == paused_at
            target = (start or paused_at - 2_000_000_000) + 1_000_000_000
            client.control_playback(PAUSE, seek_ns=target)
            _wait(lambda: client.playback[-1][3] and client.latest_time() == target, "the seek")
            assert client.messages, "messages replayed"
        finally:
            client.close()
    finally:
        proc.terminate()
        proc.wait(30)


def test_heli_sitl_run_hands_its_live_rate_to_the_live_view_and_refuses_a_bad_one(capsys):
    from helisitl.run import cli

    parser = cli.build_parser()
    given = cli.live_args(parser.parse_args(["run", "--scenario", "hover", "--live", "--live-rate", "all"]))
    assert given[-2:] == ["--live-rate", "all"]
    assert "--live-rate" not in cli.live_args(parser.parse_args(["run", "--scenario", "hover", "--live"]))
    with pytest.raises(SystemExit):
        parser.parse_args(["run", "--scenario", "hover", "--live", "--live-rate", "fast"])
    assert "--live-rate is a number of Hz or 'all'" in capsys.readouterr().err
