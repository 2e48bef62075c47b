"""A real, unmodified MAVProxy against ``heli-sitl run --scenario hover --udp ...``: it loads a
QGC WPL 110 file with ``wp load`` (local-frame x/y scaled by 1e7, not the spec's 1e4), the
autopilot flies it after ``mode AUTO`` (custom mode 3, mission), and ``wp list`` reads it back.

MAVProxy runs headless with its commands written to its stdin; only the modules needed are
loaded (``--default-modules``), so its terrain module, which would try to download tiles, never
starts. The bridge of ``heli-sitl run`` forwards every frame of the run (~5 kHz of state and
controller internals), more than MAVProxy parses on a loaded 2-core machine, so its UDP socket
drops datagrams: the test waits only for what is repeated or re-requested (HEARTBEAT modes,
the 1 Hz MISSION_CURRENT, the item transfers), and reads the one-off messages (MISSION_ACK,
MISSION_ITEM_REACHED, STATUSTEXT) from the run's log, which loses nothing.
"""

import contextlib
import os
import queue
import re
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from helisitl.logs.logseries import series_from_log
from helisitl.logs.recorder import read_log
from helisitl.testing.clients import free_udp_port, interrupt, wait_udp_flying

pytestmark = pytest.mark.slow

EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "square_local.txt"
MAVPROXY = shutil.which("mavproxy.py") or str(Path(sys.executable).parent / "mavproxy.py")


class Console:
    """MAVProxy's stdout, line by line, with waits in wall time (it has no simulated clock)."""

    def __init__(self, proc):
        self.proc, self.lines, self._q = proc, [], queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.proc.stdout:
            self._q.put(line.rstrip("\n"))

    def send(self, command: str) -> None:
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def wait_for(self, pattern: str, timeout: float):
        deadline = time.monotonic() + timeout
        rx = re.compile(pattern)
        for line in self.lines:
            if rx.search(line):
                return line
        while time.monotonic() < deadline:
            try:
                line = self._q.get(timeout=0.2)
            except queue.Empty:
                continue
            self.lines.append(line)
            if rx.search(line):
                return line
        printed = "\n".join(self.lines)
        raise AssertionError(f"MAVProxy never printed /{pattern}/ in {timeout} s; it printed:\n{printed}")


SQUARE_LISTED = [  # examples/square_local.txt as `wp list` prints it back (x/y read at 1e7)
    ["16", "1", "3.0000000000", "0.0000000000", "-10.000000"],
    ["16", "1", "3.0000000000", "3.0000000000", "-11.000000"],
    ["178", "1", "0.0000000000", "0.0000000000", "0.000000"],
    ["16", "1", "0.0000000000", "3.0000000000", "-10.000000"],
    ["16", "1", "0.0000000000", "0.0000000000", "-10.000000"],
]


@contextlib.contextmanager
def mavproxy_on_a_hover(tmp_path, log: Path, duration: float, speed=None, modules="wp,mode,cmdlong,arm",
                        flying_s=None):  # fmt: skip
    """``heli-sitl run --scenario hover --udp udpin:...`` and MAVProxy connected to its bridge:
    (console, port, mission file to load). ``flying_s``: wait until the vehicle's HEARTBEATs come that long
    before starting MAVProxy. On leaving, MAVProxy is killed and the run interrupted (its log finished)."""
    port = free_udp_port()
    pace = ["--speed", repr(speed)] if speed is not None else []
    run = subprocess.Popen([sys.executable, "-m", "helisitl.run.cli", "run", "--scenario", "hover", "--duration",
                            repr(duration), *pace, "--udp", f"udpin:127.0.0.1:{port}", "--log", str(log)],
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)  # fmt: skip
    mission = tmp_path / "square.txt"
    shutil.copy(EXAMPLE, mission)
    proxy = None
    try:
        if flying_s is not None:
            wait_udp_flying(port, flying_s)
        proxy = subprocess.Popen([MAVPROXY, "--master", f"udpout:127.0.0.1:{port}", "--default-modules", modules,
                                  "--state-basedir", str(tmp_path)],
                                 stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                 cwd=tmp_path)  # fmt: skip
        yield Console(proxy), port, mission
    finally:
        if proxy is not None:
            proxy.kill()
            proxy.wait()
        interrupt(run)  # the launcher stops its children and finishes the log


def set_mode(console: Console, pattern: str, command: str) -> None:
    """``mode ...`` until the vehicle's HEARTBEAT says it (MAVProxy's socket drops datagrams under load)."""
    for _ in range(10):
        console.send(command)
        try:
            console.wait_for(pattern, 3)
            break
        except AssertionError:
            continue
    console.wait_for(pattern, 1)


def listed_waypoints(console: Console) -> list:
    return [line.split()[:5] for line in console.lines if re.match(r"^(16|178) \d ", line)]


@pytest.mark.timeout(300)
@pytest.mark.skipif(not os.path.exists(MAVPROXY), reason="MAVProxy is not installed (pip install mavproxy)")
def test_mavproxy_loads_a_qgc_wpl_file_the_autopilot_flies_it_and_wp_list_reads_it_back(tmp_path):
    log = tmp_path / "run.mcap"
    with mavproxy_on_a_hover(tmp_path, log, 120) as (console, _, mission):
        console.wait_for(r"Detected vehicle 1:1", 120)
        console.send(f"wp load {mission}")
        console.wait_for(r"Sent all 5 waypoints", 60)
        set_mode(console, r"Mode AUTO", "mode AUTO")  # custom mode 3 (the upload may still be closing)
        console.wait_for(r"waypoint 4", 120)  # MISSION_CURRENT: flying the last item
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:  # until MISSION_CURRENT says MISSION_STATE_COMPLETE
            console.send("status MISSION_CURRENT")
            line = console.wait_for(r"MISSION_CURRENT \{", 30)
            console.lines.remove(line)
            if "mission_state : 5" in line:
                break
            time.sleep(2.0)
        else:
            raise AssertionError("the mission did not complete:\n" + "\n".join(console.lines))
        console.send("wp list")
        console.wait_for(r"Saved 5 waypoints", 60)
        assert listed_waypoints(console) == SQUARE_LISTED
    topics = ("/mav/1/1/MISSION_ACK", "/mav/1/1/MISSION_ITEM_REACHED", "/mav/1/1/STATUSTEXT")
    records = [(topic, data) for topic, _, data in read_log(log, topics=topics)]
    acks = [d["type"] for t, d in records if t.endswith("MISSION_ACK")]
    assert acks[:1] == [0]  # MAV_MISSION_ACCEPTED for the upload
    texts = [d["text"] for t, d in records if t.endswith("STATUSTEXT")]
    assert "mission of 5 items accepted, local x/y read as 1e7" in texts
    reached = [d["seq"] for t, d in records if t.endswith("MISSION_ITEM_REACHED")]
    assert reached == [0, 1, 3, 4]  # item 2 is DO_CHANGE_SPEED: no point to reach
    # where the vehicle went: through (3, 0) and (3, 3) at the file's metres, not kilometres
    series = series_from_log(log, 40000.0, 20000.0, 0.001)
    xy = series["positions"][:, 0:2]
    assert abs(xy).max() < 10.0  # a misread 1e7 would have sent it kilometres away (or been refused)
    assert min(((xy - (3.0, 3.0)) ** 2).sum(axis=1)) < 0.5**2


@pytest.mark.slow
@pytest.mark.timeout(400)
@pytest.mark.skipif(not os.path.exists(MAVPROXY), reason="MAVProxy is not installed (pip install mavproxy)")
def test_mavproxy_and_a_pymavlink_script_on_one_bridge_both_upload_a_mission_and_read_it_back(tmp_path):
    """Two ground stations at once on ``--udp udpin:...`` (each at its own address, each answered on
    it), in real time: MAVProxy uploads and lists its file, the script (heli-sitl's pymavlink API)
    uploads and downloads its own mission while MAVProxy stays connected; then MAVProxy lists again."""
    from gcs import MissionItem, Vehicle

    with mavproxy_on_a_hover(tmp_path, tmp_path / "two.mcap", 300, speed=1) as (console, port, mission):
        console.wait_for(r"Detected vehicle 1:1", 120)
        with Vehicle.connect(f"udpout:127.0.0.1:{port}", wall_factor=20.0) as script:
            script.wait_heartbeat(60)
            console.send(f"wp load {mission}")
            console.wait_for(r"Sent all 5 waypoints", 60)
            console.send("wp list")
            console.wait_for(r"Saved 5 waypoints", 60)
            ours = [MissionItem.waypoint(2.0, 1.0, -10.0), MissionItem.waypoint(-2.0, 1.5, -11.0),
                    MissionItem.waypoint(0.0, 0.0, -10.0)]  # fmt: skip
            script.mission.upload(ours, timeout_sim=30)
            assert script.mission.download(timeout_sim=30) == ours
            console.lines.clear()
            console.send("wp list")  # MAVProxy, still connected, reads back the mission now in force
            console.wait_for(r"Saved 3 waypoints", 60)  # (its x/y read at 1e7: the script uploaded at 1e4)


PARAM_H12 = r"(^|> )H12\s+\S+$"  # `param show H12`, after MAVProxy's prompt when it printed one


def param_shown(line: str) -> float:
    return float(line.split()[-1])


@pytest.mark.timeout(300)
@pytest.mark.skipif(not os.path.exists(MAVPROXY), reason="MAVProxy is not installed (pip install mavproxy)")
def test_mavproxy_wp_load_typed_right_after_connecting_then_wp_list_param_show_set_and_mode(tmp_path):
    """What a new user types the moment MAVProxy connects: ``wp load`` right after its first "Detected
    vehicle" line (a target picked from the simulator's HEARTBEAT sent it to system 0, and the mission was
    lost), ``wp list``, ``param show`` / ``param set``, and ``mode``."""
    log = tmp_path / "typed.mcap"
    # MAVProxy starts once the simulator's HEARTBEATs come beside the autopilot's, at 2 per wall second each
    session = mavproxy_on_a_hover(tmp_path, log, 600, speed=2, modules="wp,mode,cmdlong,arm,param", flying_s=3.0)
    with session as (console, _, mission):
        first = console.wait_for(r"Detected vehicle 1:\d+", 120)
        console.send(f"wp load {mission}")  # at once: before a second HEARTBEAT could come
        console.wait_for(r"Sent all 5 waypoints", 60)
        assert "Detected vehicle 1:1 " in first + " ", f"the first HEARTBEAT MAVProxy saw: {first!r}"
        console.send("wp list")
        console.wait_for(r"Saved 5 waypoints", 60)
        assert listed_waypoints(console) == SQUARE_LISTED
        console.wait_for(r"Received \d+ parameters", 60)  # the param module fetched the list at connection
        console.send("param show H12")
        old = param_shown(console.wait_for(PARAM_H12, 30))
        new = round(old * 1.1, 3)
        console.lines.clear()
        console.send(f"param set H12 {new}")  # answered with the PARAM_VALUE echo, which MAVProxy stores
        deadline = time.monotonic() + 60
        while True:
            console.send("param show H12")
            line = console.wait_for(PARAM_H12, 30)
            console.lines.remove(line)
            if param_shown(line) == pytest.approx(new, rel=1e-6):
                break
            assert time.monotonic() < deadline, f"H12 still {param_shown(line)} after param set H12 {new}"
            time.sleep(1.0)
        # MAVProxy names the custom modes with ArduCopter's table: ALT_HOLD is 2 (hold), ACRO 1 (trajectory)
        for name in ("ALT_HOLD", "ACRO"):
            set_mode(console, rf"Mode {name}\b", f"mode {name}")
            console.lines.clear()
    topics = ("/mav/1/1/STATUSTEXT", "/mav/1/1/PARAM_VALUE")
    records = [(topic, data) for topic, _, data in read_log(log, topics=topics)]
    texts = [d["text"] for t, d in records if t.endswith("STATUSTEXT")]
    assert "mission of 5 items accepted, local x/y read as 1e7" in texts
    assert "mode hold" in texts and "mode trajectory" in texts[texts.index("mode hold") :], texts
    echoes = [d["param_value"] for t, d in records if t.endswith("PARAM_VALUE") and d["param_id"] == "H12"]
    assert new in [pytest.approx(v, rel=1e-6) for v in echoes], f"no PARAM_VALUE echo of H12 = {new}: {echoes}"
