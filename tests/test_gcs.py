"""The ground station: the heli-gcs CLI (over the bus and over UDP) and the scripting API's errors,
against an autopilot hovering with the lockstep simulator."""

import math
import re
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from fakes import start_hover_flight

from gcs import MissionItem, Refused, TimedOut, Vehicle, missionfile
from gcs.transport import MavutilTransport, parse_url
from helisitl.protocol import dialect
from helisitl.protocol.constants import AUTOPILOT_COMPID, CMD_ARM_DISARM, MISSION_RESULT_NAMES
from helisitl.protocol.constants import HELI_RESULT_INVERTED as INVERTED
from helisitl.transport.bridge import start_bridge

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
INVALID_PARAM5_X = {name: value for value, name in MISSION_RESULT_NAMES.items()}["MAV_MISSION_INVALID_PARAM5_X"]
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def station(module_sitl):
    """(bus URL, UDP URL, vehicle on the bus): autopilot + lockstep simulator, hover, trajectory mode."""
    s = module_sitl
    udp = s.free_udp_port()
    with s.bus(sysid=250) as bus:
        bridge = start_bridge(bus, f"udpin:127.0.0.1:{udp}")
        try:
            v = start_hover_flight(s, bus, 2.0)
            yield f"zenoh:{s.run_id}@tcp/127.0.0.1:{s.port}", f"udpout:127.0.0.1:{udp}", v
        finally:
            s.close()
            bridge.close()


def gcs(url, *args):
    return subprocess.run([sys.executable, "-m", "gcs.cli", "--connect", url, *args], capture_output=True, text=True,
                          timeout=120)  # fmt: skip


@pytest.mark.timeout(180)
def test_cli_mission_upload_download_and_clear_over_the_bus(station, tmp_path):
    bus_url, _, _ = station
    up = gcs(bus_url, "mission", "upload", str(EXAMPLES / "survey.toml"))
    assert up.returncode == 0, up.stderr
    assert up.stdout.strip() == "mission upload: 7 items accepted"
    out = tmp_path / "back.txt"
    down = gcs(bus_url, "mission", "download", "--out", str(out))
    assert down.returncode == 0, down.stderr
    lines = down.stdout.splitlines()
    assert lines[0].split()[:2] == ["0", "DO_CHANGE_SPEED"] and lines[3].startswith("  3 NAV_WAYPOINT LOCAL_NED")
    assert missionfile.load(out) == missionfile.load(EXAMPLES / "survey.toml")  # QGC WPL 110 written back
    square = gcs(bus_url, "mission", "upload", str(EXAMPLES / "square_local.txt"))
    assert square.returncode == 0 and "5 items accepted" in square.stdout, square.stderr
    cleared = gcs(bus_url, "mission", "clear")
    assert cleared.returncode == 0 and cleared.stdout.strip() == "mission clear: accepted"


@pytest.mark.timeout(180)
def test_cli_as_a_zenoh_client_of_the_run_listens_nowhere_and_is_answered(station):
    """``?mode=client``: the station's session connects to the run's endpoint and opens no port of its own
    (a station behind a firewall); the vehicle still answers it, through that endpoint's session."""
    bus_url, _, _ = station
    client_url = bus_url + "?mode=client"
    up = gcs(client_url, "mission", "upload", str(EXAMPLES / "square_local.txt"))
    assert up.returncode == 0 and "5 items accepted" in up.stdout, up.stderr
    from gcs.transport import open_bus

    before = _listening_here()
    with open_bus(*parse_url(bus_url)[1:]):  # a peer station listens (on loopback: the run's peers link to it)
        assert len(_listening_here() - before) == 1
    with open_bus(*parse_url(client_url)[1:]) as bus:
        assert bus.config.mode == "client" and _listening_here() == before  # no port opened
    cleared = gcs(client_url, "mission", "clear")
    assert cleared.returncode == 0 and cleared.stdout.strip() == "mission clear: accepted"


def _listening_here() -> set[int]:
    """The inodes of this process's listening TCP sockets (/proc/net/tcp state 0A, against its fds)."""
    import os

    listening = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        with open(table) as f:
            next(f)
            listening |= {int(cols[9]) for cols in map(str.split, f) if cols[3] == "0A"}
    ours = set()
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            ours.add(int(target[8:-1]))
    return ours & listening


def test_bus_urls_say_run_endpoint_and_mode():
    assert parse_url("zenoh") == ("zenoh", "default", "tcp/127.0.0.1:7447", "peer")
    assert parse_url("zenoh:demo@tcp/10.0.0.2:7447?mode=client") == ("zenoh", "demo", "tcp/10.0.0.2:7447", "client")
    assert parse_url("zenoh?mode=peer") == ("zenoh", "default", "tcp/127.0.0.1:7447", "peer")
    assert parse_url("udpout:127.0.0.1:14550") is None
    for bad in ("zenoh:demo?mode=router", "zenoh:demo?speed=2"):
        with pytest.raises(ValueError, match="mode=peer|client"):
            parse_url(bad)
    assert gcs("zenoh:demo?mode=router", "mode", "hold").returncode == 2  # a usage error, said


@pytest.mark.timeout(180)
def test_cli_exit_codes_say_whether_the_vehicle_accepted(station, tmp_path):
    bus_url, _, _ = station
    far = tmp_path / "far.toml"
    far.write_text('frame = "local"\n[[item]]\nwaypoint = [500.0, 0.0, 10.0]\n')
    refused = gcs(bus_url, "mission", "upload", str(far))
    assert refused.returncode == 1
    assert "MAV_MISSION_INVALID_PARAM5_X" in refused.stderr and f"result {INVALID_PARAM5_X}" in refused.stderr
    inverted = gcs(bus_url, "boundary", "set", "X", "--lower", "14", "--upper", "3")
    assert inverted.returncode == 1 and "lower not below upper" in inverted.stderr
    bad = gcs(bus_url, "boundary", "set", "X", "--lower", "3 +* t", "--upper", "14")
    assert bad.returncode == 2 and "heli-gcs:" in bad.stderr
    assert gcs(bus_url, "mode", "acrobatic").returncode == 2
    missing = gcs(bus_url, "mission", "upload", str(tmp_path / "none.txt"))
    assert missing.returncode == 2 and "cannot read" in missing.stderr


@pytest.mark.timeout(180)
def test_cli_over_udp_boundaries_modes_status_and_watch(station):
    _, udp_url, _ = station
    armed = gcs(udp_url, "arm")
    assert armed.stdout.strip() == "arm: accepted", armed.stderr
    setb = gcs(udp_url, "boundary", "set", "Y", "--lower=-20", "--upper", "20 + sin(0.1*t)")
    assert setb.returncode == 0 and setb.stdout.strip() == "boundary Y: accepted, in force now", setb.stderr
    getb = gcs(udp_url, "boundary", "get", "Y")
    assert getb.returncode == 0
    assert getb.stdout.split() == ["Y", "lower", "-20.0", "upper", "20.0", "+", "1.0*sin(0.1*t)", "(m)"]
    traj = gcs(udp_url, "trajectory", "set", "Z", "-10")
    assert traj.returncode == 0 and traj.stdout.strip() == "trajectory Z: accepted"
    assert gcs(udp_url, "mode", "hold").returncode == 0
    assert gcs(udp_url, "mode", "trajectory").returncode == 0
    status = gcs(udp_url, "status")
    assert status.returncode == 0, status.stderr
    line = status.stdout.strip()
    assert line.startswith("t=") and " mode=trajectory armed pos=(" in line and " err=(" in line and " margin=(" in line
    watch = gcs(udp_url, "watch", "--duration", "2")
    assert watch.returncode == 0 and sum(row.startswith("t=") for row in watch.stdout.splitlines()) >= 3
    gcs(udp_url, "boundary", "set", "Y", "--lower=-50", "--upper", "50")


@pytest.mark.timeout(120)
def test_api_errors_name_the_result_or_the_simulated_time(station, udp_port):
    bus_url, udp_url, v = station
    with pytest.raises(Refused) as exc:
        v.boundaries.set("theta", lower="10", upper="-10")
    assert exc.value.code == INVERTED and "boundary theta refused" in str(exc.value)
    with pytest.raises(ValueError, match="unknown mode"):
        v.action.set_mode("acrobatic")
    with pytest.raises(Refused, match="MAV_MISSION_INVALID_PARAM7"):
        v.mission.upload([MissionItem.waypoint(0, 0, math.nan)])
    v.mission.clear()
    with pytest.raises(Refused, match=r"mode mission refused: denied \(result 2\)"):
        v.action.set_mode("mission")  # no mission to fly
    ghost = Vehicle(v.transport, target_component=99)  # nobody answers as component 99
    ghost.sim_us = v.sim_us
    with pytest.raises(TimedOut, match=r"arm: timed out after 2\.\d s of simulated time"):
        ghost.command(CMD_ARM_DISARM, 1.0, what="arm", timeout_sim=2.0)
    nobody = Vehicle(MavutilTransport(f"udpout:127.0.0.1:{udp_port}"), wall_grace=1.0, wall_factor=0.0)
    try:
        with pytest.raises(TimedOut, match="no simulated clock heard"):
            nobody.wait_heartbeat(timeout_sim=5.0)
    finally:
        nobody.close()


def _forge_clocks(bus, stop) -> None:
    """SYSTEM_TIME at t = 4e12 s every 10 ms under a stranger's key and the autopilot's (not the simulator's)."""
    mod = dialect.load()
    forged = [(s, c, bytes(mod.MAVLink_system_time_message(4_010_126_628_201_134, 0).pack(
        mod.MAVLink(None, srcSystem=s, srcComponent=c)))) for s, c in ((77, 1), (1, AUTOPILOT_COMPID))]  # fmt: skip
    while not stop.wait(0.01):
        for sysid, compid, frame in forged:
            bus.publish_frame("SYSTEM_TIME", frame, sysid=sysid, compid=compid)


@pytest.mark.timeout(180)
def test_status_ignores_and_counts_system_times_not_from_the_simulator_over_the_bus_and_udp(station):
    bus_url, udp_url, v = station
    stop = threading.Event()
    forger = threading.Thread(target=_forge_clocks, args=(v.transport.bus, stop))
    forger.start()
    try:
        lines = {url: gcs(url, "status") for url in (bus_url, udp_url)}
    finally:
        stop.set()
        forger.join()
    for url, status in lines.items():
        assert status.returncode == 0, status.stderr
        line = status.stdout.strip()
        t, ignored = float(re.match(r"t=([\d.]+)s ", line).group(1)), re.search(r" ignored_system_time=(\d+)$", line)
        assert t < 3600 and ignored is not None and int(ignored.group(1)) > 0, (url, line)
