"""A user's mission script on plain pymavlink (``mavutil.mavlink_connection("udpout:...")``, no heli-sitl
import) against ``heli-sitl run --scenario hover --udp udpin:...``: it waits for the autopilot's HEARTBEAT,
reads a parameter, uploads a QGC WPL file with ``pymavlink.mavwp``, sets mode 3 (mission) and follows
MISSION_ITEM_REACHED / MISSION_CURRENT to the end. It runs as its own process, as a user runs it; its
timeouts are wall seconds, as a script's are (the run is paced at 2x real time)."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from helisitl.logs.recorder import read_log
from helisitl.testing.clients import free_udp_port, interrupt, wait_udp_flying

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]

SCRIPT = textwrap.dedent("""
    import os
    import sys
    import time

    os.environ["MAVLINK20"] = "1"  # before mavutil is imported: the bridge speaks MAVLink 2
    from pymavlink import mavutil, mavwp

    conn = mavutil.mavlink_connection(sys.argv[1])  # udpout: the bridge learns our address from what we send
    mission_file = sys.argv[2]
    last_beat = 0.0


    def beat():
        global last_beat
        if time.time() - last_beat >= 1.0:  # a ground station's 1 Hz HEARTBEAT
            conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            last_beat = time.time()


    def receive(types, timeout=30.0, condition=lambda m: True):
        deadline = time.time() + timeout
        while time.time() < deadline:
            beat()
            msg = conn.recv_match(type=types, blocking=True, timeout=0.2)
            if msg is not None and condition(msg):
                return msg
        sys.exit(f"no {types} within {timeout} s")


    beat()
    hb = receive("HEARTBEAT")
    print(f"heartbeat from system {hb.get_srcSystem()} component {hb.get_srcComponent()} autopilot {hb.autopilot}")
    target = (hb.get_srcSystem(), hb.get_srcComponent())

    conn.mav.param_request_read_send(*target, b"H11", -1)
    p = receive("PARAM_VALUE", condition=lambda m: m.param_id == "H11")
    print(f"param H11 = {p.param_value:g}")

    loader = mavwp.MAVWPLoader(*target)
    loader.load(mission_file)
    conn.mav.mission_count_send(*target, loader.count())
    while True:
        msg = receive(["MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"])
        if msg.get_type() == "MISSION_ACK":
            break
        wp = loader.wp(msg.seq)
        if msg.get_type() == "MISSION_REQUEST":
            conn.mav.send(wp)
        else:  # the _INT form: local x/y in metres x 1e4 (the specification's scale)
            conn.mav.mission_item_int_send(*target, wp.seq, wp.frame, wp.command, wp.current, wp.autocontinue,
                                           wp.param1, wp.param2, wp.param3, wp.param4, round(wp.x * 1e4),
                                           round(wp.y * 1e4), wp.z)
    print(f"upload: {mavutil.mavlink.enums['MAV_MISSION_RESULT'][msg.type].name}")
    if msg.type != mavutil.mavlink.MAV_MISSION_ACCEPTED:
        sys.exit(1)

    conn.set_mode(3)  # DO_SET_MODE with MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom mode 3 (mission)
    ack = receive("COMMAND_ACK", condition=lambda m: m.command == mavutil.mavlink.MAV_CMD_DO_SET_MODE)
    print(f"mode: {mavutil.mavlink.enums['MAV_RESULT'][ack.result].name}")
    receive("HEARTBEAT", condition=lambda m: m.get_srcComponent() == target[1] and m.custom_mode == 3)

    reached = []
    while len(reached) < loader.count():
        msg = receive(["MISSION_ITEM_REACHED", "MISSION_CURRENT"], timeout=60.0)
        if msg.get_type() == "MISSION_ITEM_REACHED" and msg.seq not in reached:
            reached.append(msg.seq)
            print(f"reached {msg.seq}")
        elif msg.get_type() == "MISSION_CURRENT" and msg.mission_state == mavutil.mavlink.MISSION_STATE_COMPLETE:
            break
    print(f"mission complete: reached {reached}")
""")

MISSION = """QGC WPL 110
0\t1\t1\t16\t0\t0.5\t0\t0\t2\t0\t-10\t1
1\t0\t1\t16\t0\t0.5\t0\t0\t2\t2\t-10.5\t1
2\t0\t1\t16\t0\t0.5\t0\t0\t0\t0\t-10\t1
"""


def test_a_plain_pymavlink_mission_script_uploads_with_mavwp_and_follows_the_mission_to_its_end(tmp_path):
    port = free_udp_port()
    log = tmp_path / "script.mcap"
    run = subprocess.Popen([sys.executable, "-m", "helisitl.run.cli", "run", "--scenario", "hover", "--duration", "300",
                            "--speed", "2", "--udp", f"udpin:127.0.0.1:{port}", "--log", str(log)],
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)  # fmt: skip
    (tmp_path / "script.py").write_text(SCRIPT)
    (tmp_path / "mission.txt").write_text(MISSION)
    try:
        wait_udp_flying(port, 3.0)
        script = subprocess.run([sys.executable, str(tmp_path / "script.py"), f"udpout:127.0.0.1:{port}",
                                 str(tmp_path / "mission.txt")], capture_output=True, text=True, timeout=200,
                                cwd=tmp_path)  # fmt: skip
    finally:
        interrupt(run)
    out = script.stdout.splitlines()
    assert script.returncode == 0, f"the script failed ({script.returncode}):\n{script.stdout}\n{script.stderr}"
    assert out[0] == "heartbeat from system 1 component 1 autopilot 0", out  # the autopilot's (MAV_AUTOPILOT_GENERIC)
    assert out[1].startswith("param H11 = ") and float(out[1].split()[-1]) > 0
    assert out[2:4] == ["upload: MAV_MISSION_ACCEPTED", "mode: MAV_RESULT_ACCEPTED"], out
    assert out[-1] == "mission complete: reached [0, 1, 2]", out
    topics = ("/mav/1/1/MISSION_ITEM_REACHED", "/mav/1/1/STATUSTEXT")
    records = [(topic, data) for topic, _, data in read_log(log, topics=topics)]
    assert [d["seq"] for t, d in records if t.endswith("MISSION_ITEM_REACHED")] == [0, 1, 2]
    texts = [d["text"] for t, d in records if t.endswith("STATUSTEXT")]
    assert "mission of 3 items accepted" in texts, texts
