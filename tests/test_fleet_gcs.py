"""A fleet on one bus: the ground station (gcs.Fleet, heli-gcs --sysid and vehicles), the UDP bridge serving every
vehicle on one port (MAVProxy's ``vehicle N``, a pymavlink script) and one port per vehicle, each vehicle
answering for itself.

The first tests put stand-in autopilots (buses of system ids 1..3 publishing HEARTBEATs) behind a bridge; the
slow ones fly a fleet of 3 (the ``heli_fleet`` fixture: one module's fleet, set up once) at real time, so that
MAVProxy, which drops datagrams on a loaded machine, keeps up.
"""

import json
import os
import shutil
import socket
import subprocess
import sys
import time
import uuid

import pytest
from fakes import wait_until
from test_mavproxy import EXAMPLE, MAVPROXY, Console

from gcs import Answer, Fleet, MissionItem
from helisitl.protocol import dialect
from helisitl.protocol.constants import (
    AUTOPILOT_COMPID,
    DO_CHANGE_SPEED,
    GCS_COMPID,
    GCS_SYSID,
    HELI_RESULT_INVERTED,
    MAV_AUTOPILOT_GENERIC,
    MAV_TYPE_HELICOPTER,
    NAV_WAYPOINT,
    SIM_COMPID,
)
from helisitl.protocol.frames import FrameDecoder, FrameEncoder
from helisitl.testing.clients import free_udp_port
from helisitl.transport.bridge import start_bridge
from helisitl.transport.bridges import per_vehicle_urls, start_vehicle_bridges
from helisitl.transport.bus import Bus, BusConfig, free_tcp_port

mod = dialect.load()
N = 3
MAVPROXY_SYSID = 250
SPEED = 1.0  # real time: three lockstep pairs flat out starve MAVProxy and the bridge on 2 cores


def vehicle_heartbeat(custom_mode: int = 0):
    return mod.MAVLink_heartbeat_message(MAV_TYPE_HELICOPTER, MAV_AUTOPILOT_GENERIC, 0, custom_mode, 4, 3)


@pytest.fixture
def autopilots():
    """A hub (the bridge's process) and N stand-in autopilots, system ids 1..N, component 1."""
    rid, port = f"fl-{uuid.uuid4().hex[:8]}", free_tcp_port()
    with Bus(rid, GCS_SYSID, 190, "hub", BusConfig.hub(port)) as hub:
        members = [Bus(rid, sysid, AUTOPILOT_COMPID, f"autopilot-{sysid}", BusConfig.member(port))
                   for sysid in range(1, N + 1)]  # fmt: skip
        try:
            for bus in members:
                assert bus.wait_for_peer("hub", timeout=10) is not None
            yield hub, members
        finally:
            for bus in members:
                bus.close()


def beat(members, stop_after: float, until) -> None:
    """Every stand-in beats (its sysid as custom mode) every 50 ms until ``until()`` or ``stop_after`` wall s."""
    deadline = time.monotonic() + stop_after
    while time.monotonic() < deadline and not until():
        for bus in members:
            bus.publish(vehicle_heartbeat(bus.sysid))
        time.sleep(0.05)


def heartbeats_from(sock: socket.socket, decoder: FrameDecoder, seen: set) -> None:
    try:
        datagram = sock.recv(65535)
    except TimeoutError:
        return
    for msg in decoder.decode_datagram(datagram):
        if msg.get_type() == "HEARTBEAT":
            seen.add((msg.get_srcSystem(), msg.get_srcComponent()))


@pytest.mark.timeout(60)
def test_one_port_serves_every_vehicle_and_drops_frames_claiming_any_of_them(autopilots):
    hub, members = autopilots
    port = free_udp_port()
    from_udp = members[0].subscribe("HEARTBEAT")
    with (
        start_bridge(hub, f"udpin:127.0.0.1:{port}", vehicle_sysids=range(1, N + 1)) as bridge,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tool,
    ):
        tool.settimeout(0.1)
        tool.sendto(FrameEncoder(GCS_SYSID, GCS_COMPID).pack(vehicle_heartbeat()), ("127.0.0.1", port))
        assert wait_until(lambda: len(bridge.clients()) == 1)
        seen, decoder = set(), FrameDecoder()

        def all_seen() -> bool:
            heartbeats_from(tool, decoder, seen)
            return {(s, AUTOPILOT_COMPID) for s in range(1, N + 1)} <= seen

        beat(members, 10.0, all_seen)
        assert all_seen(), f"HEARTBEATs received: {sorted(seen)}"
        # a frame claiming vehicle 2 (or 3, or any component of one) never reaches the bus; a ground station's does
        for sysid, compid in ((2, AUTOPILOT_COMPID), (3, SIM_COMPID), (1, 42)):
            tool.sendto(FrameEncoder(sysid, compid).pack(vehicle_heartbeat(99)), ("127.0.0.1", port))
        tool.sendto(FrameEncoder(GCS_SYSID, GCS_COMPID).pack(vehicle_heartbeat(77)), ("127.0.0.1", port))
        assert wait_until(lambda: bridge.spoofed == 3)
        relayed = [m for m in iter(lambda: from_udp.recv(timeout=1.0), None)]
        assert [(m.get_srcSystem(), m.custom_mode) for m in relayed if m.custom_mode in (77, 99)] == [(GCS_SYSID, 77)]


@pytest.mark.timeout(60)
def test_a_system_that_beats_as_an_autopilot_is_a_vehicle_for_the_spoofing_check(autopilots):
    """A vehicle not named in ``vehicle_sysids`` is protected from its first autopilot HEARTBEAT on the bus."""
    hub, members = autopilots
    port = free_udp_port()
    with (
        start_bridge(hub, f"udpin:127.0.0.1:{port}", vehicle_sysids=(1,)) as bridge,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tool,
    ):
        assert bridge.vehicle_sysids == {1}
        beat(members, 10.0, lambda: bridge.vehicle_sysids >= {1, 2, 3})
        assert bridge.vehicle_sysids == {1, 2, 3}
        tool.sendto(FrameEncoder(3, AUTOPILOT_COMPID).pack(vehicle_heartbeat(99)), ("127.0.0.1", port))
        assert wait_until(lambda: bridge.spoofed == 1)


@pytest.mark.timeout(60)
def test_a_udp_client_claiming_an_autopilots_component_makes_no_vehicle_of_itself(autopilots):
    """Relayed by one bridge, its HEARTBEAT is on the bus like an autopilot's: no bridge takes it for a vehicle
    (which would drop that system's frames from then on)."""
    hub, members = autopilots
    port_a, port_b = free_udp_port(), free_udp_port()
    with (
        start_bridge(hub, f"udpin:127.0.0.1:{port_a}", vehicle_sysids=(1,)) as a,
        start_bridge(hub, f"udpin:127.0.0.1:{port_b}", vehicle_sysids=(1,)) as b,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger,
    ):
        stranger.sendto(FrameEncoder(7, AUTOPILOT_COMPID).pack(vehicle_heartbeat(7)), ("127.0.0.1", port_a))
        assert wait_until(lambda: a.sent_to_bus == 1)
        time.sleep(0.5)  # on the bus, and heard by both bridges
        beat(members, 10.0, lambda: a.vehicle_sysids >= {1, 2, 3} and b.vehicle_sysids >= {1, 2, 3})
        assert a.vehicle_sysids == b.vehicle_sysids == {1, 2, 3}


@pytest.mark.timeout(60)
def test_one_port_per_vehicle_serves_that_vehicle_only(autopilots):
    hub, members = autopilots
    base = free_udp_port()
    while base + N - 1 > 65535:
        base = free_udp_port()
    try:
        bridges = start_vehicle_bridges(hub, f"udpin:127.0.0.1:{base}", range(1, N + 1))
    except OSError:
        pytest.skip(f"ports {base}..{base + N - 1} not all free")
    try:
        assert {s: b.port for s, b in bridges.items()} == {1: base, 2: base + 1, 3: base + 2}
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tool:
            tool.settimeout(0.1)
            tool.sendto(FrameEncoder(GCS_SYSID, GCS_COMPID).pack(vehicle_heartbeat()), ("127.0.0.1", base + 1))
            assert wait_until(lambda: len(bridges[2].clients()) == 1)
            seen, decoder = set(), FrameDecoder()
            deadline = time.monotonic() + 2.0  # beats of all three for two wall seconds: only vehicle 2's arrive

            def done() -> bool:
                heartbeats_from(tool, decoder, seen)
                return time.monotonic() > deadline

            beat(members, 10.0, done)
            assert seen == {(2, AUTOPILOT_COMPID)}
            # and vehicle 2's own port refuses frames claiming vehicle 1 as every other port does
            tool.sendto(FrameEncoder(1, AUTOPILOT_COMPID).pack(vehicle_heartbeat(99)), ("127.0.0.1", base + 1))
            assert wait_until(lambda: bridges[2].spoofed == 1)
    finally:
        for bridge in bridges.values():
            bridge.close()


def test_per_vehicle_urls_follow_px4s_convention_and_refuse_what_has_no_port():
    assert per_vehicle_urls("udpin:127.0.0.1:14540", [1, 2, 3]) == {
        1: "udpin:127.0.0.1:14540", 2: "udpin:127.0.0.1:14541", 3: "udpin:127.0.0.1:14542"}  # fmt: skip
    for base, sysids in (("udpin:127.0.0.1:65535", [1, 2]), ("udpin:127.0.0.1:x", [1]), ("udpin::1", [0])):
        with pytest.raises(ValueError, match="udpin"):
            per_vehicle_urls(base, sysids)


def test_a_fleet_operation_is_answered_per_vehicle_and_one_refusal_stops_no_other():
    from gcs.errors import Refused, TimedOut

    class Stand:  # what Fleet.each hands the operation: a vehicle, by sysid
        def __init__(self, sysid):
            self.sysid = sysid

    fleet = Fleet(lambda sysid: None, None)
    fleet.vehicle = Stand  # the operation below is all that runs
    asked = []

    def operation(v):
        asked.append(v.sysid)
        if v.sysid == 2:
            raise Refused("boundary X", HELI_RESULT_INVERTED, "lower not below upper")
        if v.sysid == 3:
            raise TimedOut("boundary X: timed out")

    answers = fleet.each(operation, sysids=[3, 1, 2, 4])
    assert asked == [1, 2, 3, 4]
    assert answers[1] == Answer(1, True, 0, "accepted") and answers[4].accepted
    assert (answers[2].accepted, answers[2].code) == (False, HELI_RESULT_INVERTED)
    assert (answers[3].accepted, answers[3].code) == (False, None)


# -- a fleet of 3 in flight -------------------------------------------------------------------------


@pytest.fixture(scope="module")
def fleet3(heli_fleet):
    return heli_fleet(n=N, speed=SPEED)


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_pymavlink_script_on_the_one_port_sees_every_autopilots_heartbeat(fleet3):
    conn = dialect.mavlink_connection(fleet3.udp(), source_system=GCS_SYSID, source_component=GCS_COMPID)
    try:
        seen = set()
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and len(seen) < N:
            # an onboard controller's HEARTBEAT (the bridge learns our address) arms no GCS-lost failsafe
            conn.mav.heartbeat_send(mod.MAV_TYPE_ONBOARD_CONTROLLER, mod.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            msg = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if msg is not None and msg.get_srcComponent() == AUTOPILOT_COMPID:
                seen.add(msg.get_srcSystem())
        assert seen == set(range(1, N + 1))
    finally:
        conn.close()
    with Fleet.connect(fleet3.udp(), wall_factor=20.0) as over_udp:  # and gcs.Fleet over the same port
        assert over_udp.wait_for(N, timeout=30) == [1, 2, 3]
        assert over_udp.vehicle(3).telemetry.mode() == "trajectory"


def mission_of(sysid: int) -> list:
    return [MissionItem.waypoint(float(sysid), 1.0, -10.0), MissionItem.waypoint(-1.0, float(sysid), -10.0)]


@pytest.mark.slow
@pytest.mark.timeout(400)
@pytest.mark.skipif(not os.path.exists(MAVPROXY), reason="MAVProxy is not installed (pip install mavproxy)")
def test_mavproxy_vehicle_2_then_wp_load_reaches_vehicle_2_only(fleet3, tmp_path):
    fleet = fleet3.fleet
    before = fleet.mission_upload(mission_of(0), timeout_sim=30)  # each its own mission first
    assert all(a.accepted for a in before.values()), before
    # system 250, not the watched ground station (255): its leaving sets off no vehicle's ground-station-lost hold
    proxy = subprocess.Popen([MAVPROXY, "--master", fleet3.udp(), "--source-system", str(MAVPROXY_SYSID),
                              "--default-modules", "wp,mode,cmdlong", "--state-basedir", str(tmp_path)],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                             cwd=tmp_path)  # fmt: skip
    try:
        console = Console(proxy)
        for sysid in range(1, N + 1):
            console.wait_for(rf"Detected vehicle {sysid}:1\b", 120)
        console.send("vehicle 2")
        console.wait_for(r"Set vehicle 2", 30)
        console.send(f"wp load {EXAMPLE}")
        console.wait_for(r"Sent all 5 waypoints", 60)
    finally:
        proxy.kill()
        proxy.wait()
    downloaded = {sysid: fleet.vehicle(sysid).mission.download(timeout_sim=30) for sysid in range(1, N + 1)}
    # the square of the file: its 5 commands; x/y come back in the scale MAVProxy wrote them (1e7, read here at 1e4)
    square = [NAV_WAYPOINT, NAV_WAYPOINT, DO_CHANGE_SPEED, NAV_WAYPOINT, NAV_WAYPOINT]
    assert [item.command for item in downloaded[2]] == square
    assert [item.x for item in downloaded[2]][:2] == [pytest.approx(3.0e3), pytest.approx(3.0e3)]
    assert downloaded[1] == mission_of(0) and downloaded[3] == mission_of(0), "another vehicle's mission changed"


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_fleet_boundary_update_is_answered_per_vehicle_and_an_invalid_one_changes_nothing(fleet3):
    fleet = fleet3.fleet
    assert fleet.wait_for(N, timeout=30) == [1, 2, 3]
    answers = fleet.boundaries_set("Y", lower="-7", upper="7", timeout_sim=30)
    assert sorted(answers) == [1, 2, 3] and all(a.accepted for a in answers.values()), answers
    refused = fleet.boundaries_set("Y", lower="6", upper="-6", timeout_sim=30)
    codes = {s: (a.accepted, a.code) for s, a in refused.items()}
    assert codes == {s: (False, HELI_RESULT_INVERTED) for s in (1, 2, 3)}, refused
    for sysid in (1, 2, 3):
        lower, upper = fleet.vehicle(sysid).boundaries.get("Y", timeout_sim=30)["Y"]
        assert (float(lower.text()), float(upper.text())) == (-7.0, 7.0), f"vehicle {sysid}: not the previous bounds"


def heli_gcs(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gcs.cli", *args], capture_output=True, text=True, timeout=120)


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_heli_gcs_vehicles_lists_each_and_sysid_addresses_that_vehicle_only(fleet3):
    listed = heli_gcs("--connect", fleet3.url, "--timeout", "30", "vehicles", "--json")
    assert listed.returncode == 0, listed.stderr
    rows = json.loads(listed.stdout)
    assert [r["sysid"] for r in rows] == [1, 2, 3]
    assert all(r["mode"] == "trajectory" and r["armed"] and r["position"] is not None for r in rows), rows
    assert all(abs(r["position"][2] - -10.0) < 1.0 for r in rows), rows  # each hovering at its 10 m
    lines = heli_gcs("--connect", fleet3.url, "vehicles").stdout.splitlines()
    assert [line.split()[1] for line in lines] == ["1", "2", "3"], lines
    done = heli_gcs("--connect", fleet3.url, "--sysid", "2", "--timeout", "30", "boundary", "set", "X",
                    "--lower", "-8", "--upper", "8")  # fmt: skip
    assert done.returncode == 0, done.stderr
    shown = {s: float(fleet3.fleet.vehicle(s).boundaries.get("X", timeout_sim=30)["X"][0].text()) for s in (1, 2, 3)}
    assert shown[2] == -8.0 and shown[1] != -8.0 and shown[3] != -8.0, shown


def heli_log(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "helisitl.logs.logcli", *args], capture_output=True, text=True,
                          timeout=120)  # fmt: skip


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_heli_log_reads_one_vehicle_of_the_fleets_log_by_sysid(fleet3, tmp_path):
    fleet3.fly_until(12.0, timeout_sim=60)  # past the recorder's first chunks
    # a copy of the log as it is now (read up to its last complete chunk): metrics read a log twice, and the
    # recorder's file grows in between
    log = tmp_path / "now.mcap"
    shutil.copyfile(fleet3.log_path, log)
    scored = {}
    for sysid in (1, 2):
        done = heli_log("metrics", str(log), "--json", "--settle", "1", "--sysid", str(sysid))
        assert done.returncode == 0, done.stderr
        scored[sysid] = json.loads(done.stdout)
    assert scored[1] != scored[2], "vehicles 1 and 2 (their own noise) scored the same"
    assert set(fleet3.metrics(2)) == set(scored[2])  # the fixture's own scoring, of one vehicle's channels
    absent = heli_log("metrics", str(log), "--sysid", "4")
    assert absent.returncode == 2 and "of system 4" in absent.stderr, absent.stderr
    exported = heli_log("export", str(log), "--csv", str(tmp_path / "csv"), "--sysid", "2",
                        "--topic", "ODOMETRY")  # fmt: skip
    assert exported.returncode == 0, exported.stderr
    assert sorted(p.name for p in (tmp_path / "csv").glob("*.csv")) == [f"ODOMETRY_2_{SIM_COMPID}.csv"]
    info = heli_log("info", str(log), "--sysid", "2")
    assert info.returncode == 0, info.stderr
    systems = {line.split("/")[2] for line in info.stdout.splitlines() if line.startswith("/raw/")}
    assert systems == {"2"}, info.stdout


def own_ports(fleet) -> dict[int, str]:
    """One port per vehicle of ``fleet`` from a free base port (the test skipped when they are not all free)."""
    base = free_udp_port()
    while base + N - 1 > 65535:
        base = free_udp_port()
    try:
        return fleet.udp_per_vehicle(base)
    except OSError:
        pytest.skip(f"ports {base}..{base + N - 1} not all free")


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_each_vehicles_own_port_serves_it_alone_to_a_single_vehicle_client(fleet3):
    urls = own_ports(fleet3)
    conn = dialect.mavlink_connection(urls[2], source_system=GCS_SYSID, source_component=GCS_COMPID)
    try:
        systems = set()
        deadline = time.monotonic() + 8.0  # a few HEARTBEATs of each vehicle's autopilot and simulator
        while time.monotonic() < deadline:
            conn.mav.heartbeat_send(mod.MAV_TYPE_ONBOARD_CONTROLLER, mod.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            msg = conn.recv_match(blocking=True, timeout=0.5)
            if msg is not None and msg.get_type() != "BAD_DATA":
                systems.add(msg.get_srcSystem())
        assert systems == {2}, f"frames of systems {sorted(systems)} on vehicle 2's own port"
    finally:
        conn.close()


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_mavsdk_on_vehicle_3s_own_port_finds_vehicle_3(fleet3):
    """A single-vehicle client takes the first autopilot it hears: on a vehicle's own port, that vehicle."""
    sdk = pytest.importorskip("mavsdk", minversion="4.1", reason="MAVSDK 4.x is not installed (pip install mavsdk)")
    urls = own_ports(fleet3)
    client = sdk.Mavsdk(sdk.Configuration.create_with_component_type(sdk.ComponentType.GROUND_STATION))
    try:
        client.add_any_connection("udpout://" + urls[3].removeprefix("udpout:"))
        system = client.first_autopilot(timeout_s=30.0)
        assert system is not None and system.get_system_id() == 3
    finally:
        client.destroy()
