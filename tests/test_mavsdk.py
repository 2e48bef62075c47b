"""MAVSDK 4.x (the C++ library's Python binding, unmodified) against a hover run on the UDP bridge, as a
new user connects it: ``udpout://127.0.0.1:PORT`` to the bridge's ``udpin:127.0.0.1:PORT`` (the bridge on
the run's hub bus, as ``heli-sitl run --udp`` opens it on the launcher's).

Two runs, each shared by its module's tests: one flying (armed, mode trajectory) and one in standby
(connected, nothing loaded, not armed: the vehicle on the ground). Both are paced at real time, since
MAVSDK's own timeouts and retries are in wall seconds; the waits of the run itself are in simulated time.
The last test reads back from the flying run's log every request a MAVSDK plugin sent and the vehicle's
answers (printed with ``-s``): each request must have one.
"""

from __future__ import annotations

import math
import re
import time
from collections import Counter, defaultdict
from dataclasses import dataclass

import pytest

mavsdk = pytest.importorskip("mavsdk", minversion="4.1", reason="MAVSDK 4.x is not installed (pip install mavsdk)")

from fakes import decoded_frames  # noqa: E402
from mavsdk import ComponentType, Configuration, Mavsdk, MavsdkError  # noqa: E402
from mavsdk.plugins.action import Action, ActionError, ActionResult  # noqa: E402
from mavsdk.plugins.info import Info  # noqa: E402
from mavsdk.plugins.mission_raw import MissionItem, MissionRaw  # noqa: E402
from mavsdk.plugins.param import Param  # noqa: E402
from mavsdk.plugins.telemetry import LandedState, Telemetry  # noqa: E402

from helisitl.logs.recorder import read_log  # noqa: E402
from helisitl.protocol import dialect  # noqa: E402
from helisitl.protocol.constants import (  # noqa: E402
    AUTOPILOT_COMPID,
    CMD_ARM_DISARM,
    FRAME_GLOBAL_RELATIVE_ALT_INT,
    FRAME_LOCAL_NED,
    GLOBAL_SCALE,
    LOCAL_SCALE_SPEC,
    MAV_MODE_FLAG_SAFETY_ARMED,
    MAV_RESULT_NAMES,
    MISSION_RESULT_NAMES,
    MISSION_TYPE_MISSION,
    NAV_WAYPOINT,
)
from helisitl.protocol.frames import FrameDecoder  # noqa: E402
from helisitl.testing.harness import HeliRun  # noqa: E402
from helisitl.testing.options import Options  # noqa: E402
from helisitl.transport.bridge import start_bridge  # noqa: E402

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]

mod = dialect.load()
MAVSDK_SYSID = 245  # MAVSDK's own system id as a ground station (QGroundControl and MAVProxy use 255)
WALL_S = 30.0  # wall seconds a MAVSDK call or a wait for what it caused may take on a loaded 2-core machine
HOVER_Z = (-10.5, -9.5)
# the capabilities a ground station reads from AUTOPILOT_VERSION to decide how to talk (QGroundControl: MISSION_INT),
# and one of the ways a parameter's value may travel in PARAM_VALUE's float
CAPABILITIES = ("MAVLINK2", "MISSION_INT", "COMMAND_INT")
PARAM_ENCODINGS = ("PARAM_FLOAT", "PARAM_ENCODE_BYTEWISE", "PARAM_ENCODE_C_CAST")
# points of a small square in the hover's bounds, metres north, east, down of the origin
SQUARE = ((1.0, 0.0, -10.0), (1.0, 1.0, -10.5), (0.0, 1.0, -10.0), (-1.0, 0.0, -10.5), (0.0, 0.0, -10.0))
M_PER_DEG_LAT = 111_320.0


@dataclass
class Client:
    run: HeliRun
    mavsdk: Mavsdk
    system: object
    bridge: object

    def plugin(self, cls):
        return cls(self.system)


def _connect(tmp_path_factory, tag: str, options: Options):
    run = HeliRun(tag, tmp_path_factory.mktemp(tag), options)
    bridge = client = None
    try:
        run.open()
        port = run.free_udp_port()
        bridge = start_bridge(run._bus, f"udpin:127.0.0.1:{port}")
        client = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        client.add_any_connection(f"udpout://127.0.0.1:{port}")
        system = client.first_autopilot(timeout_s=WALL_S)
        assert system is not None, f"MAVSDK found no autopilot within {WALL_S} s"
        assert system.get_system_id() == 1
        yield Client(run, client, system, bridge)
    finally:
        if client is not None:
            client.destroy()
        if bridge is not None:
            bridge.close()
        run.close()


@pytest.fixture(scope="module")
def flying(tmp_path_factory):
    """MAVSDK connected to a hover run that is armed and flying its trajectory."""
    yield from _connect(tmp_path_factory, "mavsdk-fly", Options(scenario="hover", speed=1.0, duration=3600.0))


@pytest.fixture(scope="module")
def standby(tmp_path_factory):
    """MAVSDK connected to a run in standby: nothing loaded, not armed (on the ground)."""
    yield from _connect(tmp_path_factory, "mavsdk-standby",
                        Options(scenario="hover", speed=1.0, duration=3600.0, fly=False))  # fmt: skip


def wait_wall(predicate, what: str, run: HeliRun, timeout: float = WALL_S):
    """``predicate()`` until it holds (the run's vehicle pumped meanwhile), or fail naming ``what``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        run.vehicle.pump()
        run.check()
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"{what}: not within {timeout:g} s of wall time")


def answered(call, run: HeliRun, error=MavsdkError):
    """``call()``'s value once it stops raising ``error``: MAVSDK asks for what its getters return when it
    discovers the vehicle (AUTOPILOT_VERSION for ``Info``), and raises until the answer is in."""
    failure = None

    def attempt():
        nonlocal failure
        try:
            return (call(),)
        except error as exc:
            failure = exc
            return None

    try:
        return wait_wall(attempt, "MAVSDK's answer", run)[0]
    except AssertionError:
        raise AssertionError(f"MAVSDK kept failing for {WALL_S:g} s: {failure}") from None


def armed_by_heartbeat(run: HeliRun) -> bool:
    return bool(run.vehicle.last["HEARTBEAT"].base_mode & MAV_MODE_FLAG_SAFETY_ARMED)


def statustexts_after(run: HeliRun, t0: float) -> list[str]:
    """The vehicle's STATUSTEXTs since simulated time ``t0`` (the run's traced vehicle keeps them, each
    stamped ``[t=12.34s]``, or ``[t=?]`` before the clock)."""
    out = []
    for line in run.vehicle.status_tail:
        stamp, _, text = line.partition("] ")
        t = stamp.removeprefix("[t=").removesuffix("s")
        if t != "?" and float(t) >= t0:
            out.append(text)
    return out


def home_of(telemetry: Telemetry):
    home = telemetry.home()
    return home if math.isfinite(home.latitude_deg) and math.isfinite(home.longitude_deg) else None


# -- telemetry and info ---------------------------------------------------------------------------
def test_telemetry_shows_the_hover_where_the_vehicle_is(flying):
    run, telemetry = flying.run, flying.plugin(Telemetry)
    run.fly_until(5.0)  # the climb from 9 m is over
    run.hold_within(1.0, Z=HOVER_Z)
    home, position, attitude = telemetry.home(), telemetry.position(), telemetry.attitude_euler()
    assert 9.5 < position.relative_altitude_m < 10.5, position
    assert abs(position.latitude_deg - home.latitude_deg) * M_PER_DEG_LAT < 1.0, (position, home)
    assert abs(position.longitude_deg - home.longitude_deg) * M_PER_DEG_LAT < 1.0, (position, home)
    assert abs(attitude.roll_deg) < 5.0 and abs(attitude.pitch_deg) < 5.0, attitude
    assert telemetry.armed() and telemetry.in_air()
    assert telemetry.landed_state() == LandedState.IN_AIR
    telemetry.flight_mode()  # answers (a generic autopilot's custom modes have no MAVSDK name)


def test_info_reads_autopilot_version_with_its_capabilities_and_a_stable_uid(flying):
    info = flying.plugin(Info)
    version = answered(info.get_version, flying.run)  # MAVSDK asks with MAV_CMD_REQUEST_MESSAGE (params 2-7 NaN)
    first, again = answered(info.get_identification, flying.run), info.get_identification()
    assert first.hardware_uid and set(first.hardware_uid) != {"0"}, first.hardware_uid
    assert (again.hardware_uid, again.legacy_uid) == (first.hardware_uid, first.legacy_uid)
    assert (version.flight_sw_major, version.flight_sw_minor, version.flight_sw_patch) != (0, 0, 0), version
    topic = f"/raw/1/{AUTOPILOT_COMPID}/AUTOPILOT_VERSION"  # in the log once the recorder flushed (~1 wall s)
    frames = wait_wall(lambda: [data for _, _, data in read_log(flying.run.log_path, topics=[topic])],
                       "AUTOPILOT_VERSION from the autopilot in the log", flying.run)  # fmt: skip
    capabilities = FrameDecoder().decode(frames[-1]).capabilities
    missing = [name for name in CAPABILITIES if not capabilities & getattr(mod, f"MAV_PROTOCOL_CAPABILITY_{name}")]
    assert not missing, f"AUTOPILOT_VERSION.capabilities {capabilities:#x} lacks {missing}"
    encodings = [name for name in PARAM_ENCODINGS if capabilities & getattr(mod, f"MAV_PROTOCOL_CAPABILITY_{name}")]
    assert len(encodings) == 1, f"AUTOPILOT_VERSION.capabilities {capabilities:#x}: parameter encodings {encodings}"


# -- parameters ----------------------------------------------------------------------------------
def vehicle_parameters(run: HeliRun) -> tuple[set[str], int]:
    """The parameter names the vehicle sent in PARAM_VALUE (the log so far) and the count it declares."""
    names, count = set(), 0
    for _, _, msg in decoded_frames(run.log_path, [f"/raw/1/{AUTOPILOT_COMPID}/PARAM_VALUE"]):
        names.add(msg.param_id)
        count = msg.param_count
    return names, count


def complete(listed: tuple[set[str], int]):
    """``listed`` once it holds every parameter it declares (the recorder flushes about once a wall second)."""
    names, count = listed
    return listed if count and len(names) == count else None


def test_all_parameters_are_read_and_one_is_set(flying):
    param = flying.plugin(Param)
    everything = param.get_all_params()  # PARAM_REQUEST_LIST, and reads by index of any missed
    floats = {p.name: p.value for p in everything.float_params}
    ints = {p.name: p.value for p in everything.int_params}
    names, count = wait_wall(
        lambda: complete(vehicle_parameters(flying.run)), "the PARAM_VALUEs in the log", flying.run
    )
    assert len(floats) + len(ints) == count, f"MAVSDK listed {len(floats) + len(ints)} of {count} parameters"
    assert set(floats) | set(ints) == names, "MAVSDK's list of the parameters differs from the vehicle's"
    name = "H12"  # a gain (REAL32), settable in flight
    assert name in floats
    old = param.get_param_float(name)
    new = old * 1.1
    try:
        param.set_param_float(name, new)  # PARAM_SET, answered with the PARAM_VALUE echo
        assert param.get_param_float(name) == pytest.approx(new, rel=1e-6)
    finally:
        param.set_param_float(name, old)
    assert param.get_param_float(name) == pytest.approx(old, rel=1e-6)


# -- missions ------------------------------------------------------------------------------------
def waypoint(seq: int, frame: int, x: int, y: int, z: float) -> MissionItem:
    # hold 0 s, acceptance radius 0.5 m, pass-through 0, yaw NaN (keep the heading), as MAVSDK's users write it
    return MissionItem(seq, frame, NAV_WAYPOINT, int(seq == 0), 1, 0.0, 0.5, 0.0, math.nan, x, y, z,
                       MISSION_TYPE_MISSION)  # fmt: skip


def local_square() -> list[MissionItem]:
    return [waypoint(i, FRAME_LOCAL_NED, round(n * LOCAL_SCALE_SPEC), round(e * LOCAL_SCALE_SPEC), d)
            for i, (n, e, d) in enumerate(SQUARE)]  # fmt: skip


def global_square(home) -> list[MissionItem]:
    out = []
    for i, (n, e, d) in enumerate(SQUARE):
        lat = home.latitude_deg + n / M_PER_DEG_LAT
        lon = home.longitude_deg + e / (M_PER_DEG_LAT * math.cos(math.radians(home.latitude_deg)))
        out.append(waypoint(i, FRAME_GLOBAL_RELATIVE_ALT_INT, round(lat * GLOBAL_SCALE), round(lon * GLOBAL_SCALE), -d))
    return out


def fields(item: MissionItem) -> tuple:
    """What an item says, NaN compared as NaN."""
    values = (item.seq, item.frame, item.command, item.autocontinue, item.param1, item.param2, item.param3,
              item.param4, item.x, item.y, item.z, item.mission_type)  # fmt: skip
    return tuple("nan" if isinstance(v, float) and math.isnan(v) else v for v in values)


def test_mission_raw_upload_download_and_clear_in_local_and_global_frames_back_to_back(flying):
    """The sequence MAVSDK timed out on: a download (closed with MISSION_ACK) right before an upload in
    LOCAL_NED, then GLOBAL_RELATIVE_ALT_INT right after, each read back, then cleared."""
    mission, telemetry = flying.plugin(MissionRaw), flying.plugin(Telemetry)
    home = wait_wall(lambda: home_of(telemetry), "HOME_POSITION in MAVSDK", flying.run)
    mission.download_mission()  # whatever is there (the run's first mission): its closing MISSION_ACK is what matters
    local, global_ = local_square(), global_square(home)
    for name, items in (("local", local), ("global", global_), ("local again", local)):
        mission.upload_mission(items)  # right after the download that closed with MISSION_ACK ACCEPTED
        back = mission.download_mission()
        assert [fields(i) for i in back] == [fields(i) for i in items], f"{name}: the mission read back differs"
    mission.clear_mission()
    assert mission.download_mission() == []


# -- arming --------------------------------------------------------------------------------------
def test_arm_on_the_ground_and_disarm_there(standby):
    run, action, telemetry = standby.run, standby.plugin(Action), standby.plugin(Telemetry)
    assert not armed_by_heartbeat(run) and not telemetry.in_air()
    action.arm()  # MAV_CMD_COMPONENT_ARM_DISARM, param1 = 1, params 2-7 NaN
    wait_wall(lambda: armed_by_heartbeat(run) and telemetry.armed(), "armed in the HEARTBEAT", run)
    action.disarm()  # param1 = 0, params 2-7 NaN: on the ground, so accepted
    wait_wall(lambda: not armed_by_heartbeat(run) and not telemetry.armed(), "disarmed in the HEARTBEAT", run)


def test_a_disarm_in_flight_is_refused_as_in_flight(flying):
    run, action = flying.run, flying.plugin(Action)
    run.fly_until(3.0)
    t0 = run.time()
    with pytest.raises(ActionError) as refused:
        action.disarm()
    assert refused.value.result in (ActionResult.COMMAND_DENIED, ActionResult.COMMAND_DENIED_NOT_LANDED,
                                    ActionResult.FAILED), refused.value  # fmt: skip
    run.fly_until(t0 + 2.0)
    assert armed_by_heartbeat(run), "the vehicle disarmed in flight"
    run.hold_within(1.0, Z=HOVER_Z)
    texts = statustexts_after(run, t0)
    assert any(re.search(r"in flight|flying|in the air|not landed", t, re.I) for t in texts), (
        f"no STATUSTEXT saying the disarm was refused for being in flight; the vehicle said {texts}"
    )
    # the refused request was MAVSDK's own, with NaN in the parameters a disarm does not use
    disarms = [m for m in requests(run.log_path) if m.get_type() == "COMMAND_LONG" and m.command == CMD_ARM_DISARM]
    assert disarms and all(math.isnan(v) for v in (disarms[-1].param3, disarms[-1].param4, disarms[-1].param7))


# -- every request answered, from the log ----------------------------------------------------------
ANSWERS = {  # what a request is answered with (the mission protocol's transfers by their next step)
    "COMMAND_LONG": ("COMMAND_ACK",), "COMMAND_INT": ("COMMAND_ACK",), "SET_MODE": ("COMMAND_ACK",),
    "PARAM_REQUEST_LIST": ("PARAM_VALUE",), "PARAM_REQUEST_READ": ("PARAM_VALUE",), "PARAM_SET": ("PARAM_VALUE",),
    "MISSION_REQUEST_LIST": ("MISSION_COUNT",), "MISSION_COUNT": ("MISSION_REQUEST_INT", "MISSION_ACK"),
    "MISSION_ITEM_INT": ("MISSION_REQUEST_INT", "MISSION_ACK"), "MISSION_REQUEST_INT": ("MISSION_ITEM_INT",),
    "MISSION_CLEAR_ALL": ("MISSION_ACK",), "TIMESYNC": ("TIMESYNC",), "PING": ("PING",),
}  # fmt: skip
# the recorder stamps what has no time of its own with the simulator's clock when it reaches the recorder, so a
# request relayed through the bridge can be stamped after its answer: answers are taken up to this much early
ANSWER_SLACK_NS = 500_000_000
RECENT_NS = 2_000_000_000  # a request in the log's last 2 simulated seconds may have its answer still on the way
NOT_REQUESTS = {"HEARTBEAT", "MISSION_ACK", "SYSTEM_TIME"}  # what needs no answer (MISSION_ACK closes a transfer)


def requests(path, sysid: int = MAVSDK_SYSID) -> list:
    return [m for _, _, m in decoded_frames(path, [f"/raw/{sysid}/"])]


def request_key(msg) -> tuple:
    """A request's kind: its name, with the command or the parameter it is about."""
    kind = msg.get_type()
    if kind in ("COMMAND_LONG", "COMMAND_INT"):
        if msg.command in (mod.MAV_CMD_REQUEST_MESSAGE, mod.MAV_CMD_SET_MESSAGE_INTERVAL):
            return kind, msg.command, _message_name(msg.param1)  # which message
        return kind, msg.command
    if kind in ("PARAM_REQUEST_READ", "PARAM_SET"):
        return kind, msg.param_id
    return (kind,)


def _message_name(msgid: float) -> str:
    cls = mod.mavlink_map.get(int(msgid)) if math.isfinite(msgid) else None
    return cls.msgname if cls is not None else f"id {msgid:g}"


def answer_label(msg) -> str:
    kind = msg.get_type()
    if kind == "COMMAND_ACK":
        return f"COMMAND_ACK {MAV_RESULT_NAMES.get(msg.result, msg.result)}"
    if kind == "MISSION_ACK":
        return f"MISSION_ACK {MISSION_RESULT_NAMES.get(msg.type, msg.type)}"
    return kind


def exchanges(path, sysid: int = MAVSDK_SYSID) -> dict[tuple, dict]:
    """Per kind of request that ``sysid`` sent: how many, how many were answered, and with what (answers
    addressed to ``sysid`` or to everyone, each taken by the oldest open request it answers, in simulated
    time with answers up to ``ANSWER_SLACK_NS`` early)."""
    own = f"/raw/{sysid}/"
    stream = sorted(decoded_frames(path, [own, f"/raw/1/{AUTOPILOT_COMPID}/"]),
                    key=lambda e: e[1] + (0 if e[0].startswith(own) else ANSWER_SLACK_NS))  # fmt: skip
    recent = stream[-1][1] - RECENT_NS if stream else 0
    table: dict[tuple, dict] = defaultdict(lambda: {"sent": 0, "answered": 0, "answers": Counter()})
    pending: dict[str, list[tuple]] = defaultdict(list)  # answer name -> open request keys, oldest first
    for topic, t, msg in stream:
        kind = msg.get_type()
        if topic.startswith(own):
            if kind in NOT_REQUESTS or t > recent:
                continue
            key = request_key(msg)
            table[key]["sent"] += 1
            for answer in ANSWERS.get(kind, ()):
                pending[answer].append((key, msg))
            if kind not in ANSWERS:
                table[key]["answers"]["(not a known request)"] += 1
            continue
        if kind in pending and pending[kind] and pending[kind][0][1] is None:  # a requested message, after its ACK
            key, _ = pending[kind].pop(0)
            table[key]["answers"][f"then {kind}"] += 1
            continue
        if getattr(msg, "target_system", 0) not in (0, sysid) or kind not in pending:
            continue
        for key, request in pending[kind]:
            if _answers(request, msg):
                table[key]["answered"] += 1
                table[key]["answers"][answer_label(msg)] += 1
                for other in ANSWERS[request.get_type()]:  # answered: no longer open under its other answers
                    pending[other] = [p for p in pending[other] if p[1] is not request]
                if (
                    request.get_type() in ("COMMAND_LONG", "COMMAND_INT")
                    and request.command == mod.MAV_CMD_REQUEST_MESSAGE
                ):
                    pending[_message_name(request.param1)].append((key, None))  # and the message itself
                break
    return dict(table)


def _answers(request, answer) -> bool:
    kind = request.get_type()
    if kind in ("COMMAND_LONG", "COMMAND_INT"):
        return answer.command == request.command
    if kind == "SET_MODE":
        return answer.command == mod.MAVLINK_MSG_ID_SET_MODE
    if kind in ("PARAM_REQUEST_READ", "PARAM_SET") and request.param_id:
        return answer.param_id == request.param_id or (kind == "PARAM_REQUEST_READ" and request.param_index >= 0)
    if kind == "TIMESYNC":
        return request.tc1 == 0 and answer.ts1 == request.ts1
    if kind == "PING":
        return answer.seq == request.seq and answer.target_system == request.get_srcSystem()
    return True


def describe(key: tuple) -> str:
    if key[0] in ("COMMAND_LONG", "COMMAND_INT"):
        name = mod.enums["MAV_CMD"][key[1]].name if key[1] in mod.enums["MAV_CMD"] else str(key[1])
        return " ".join((key[0], name, *key[2:]))
    return " ".join(str(k) for k in key)


@pytest.mark.parametrize("which", ["flying", "standby"])
def test_every_request_mavsdk_sent_was_answered(which, request):
    run = request.getfixturevalue(which).run
    run.fly_until(run.time() + 2.0)  # the recorder flushes about once a wall second
    time.sleep(2.0)
    table = exchanges(run.log_path)
    print(f"\nMAVSDK's requests to the {which} vehicle and its answers (from the log):")
    for key, row in sorted(table.items(), key=lambda kv: describe(kv[0])):
        answers = ", ".join(f"{label} x{n}" for label, n in sorted(row["answers"].items())) or "none"
        print(f"  {describe(key):62s} sent {row['sent']:3d}, answered {row['answered']:3d}: {answers}")
    assert table, "no request from MAVSDK in the log"
    unanswered = {describe(k): row for k, row in table.items() if row["answered"] < row["sent"] and
                  k[0] not in ("PARAM_REQUEST_LIST",)}  # fmt: skip
    assert not unanswered, f"requests without an answer: {unanswered}"
    for key, row in table.items():
        if key[0] == "PARAM_REQUEST_LIST":
            assert row["answered"] >= 1, "PARAM_REQUEST_LIST got no PARAM_VALUE"
