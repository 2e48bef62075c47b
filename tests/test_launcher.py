"""`heli-sitl run` as a launcher of processes: Ctrl-C and a dying child end the run cleanly."""

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from helisitl.logs.recorder import count_messages

pytestmark = pytest.mark.slow


def children_of(pid: int) -> dict[int, str]:
    """{pid: command line} of the direct children of ``pid`` (from /proc)."""
    out = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            ppid = int(stat.rsplit(")", 1)[1].split()[1])
            if ppid == pid:
                out[int(entry.name)] = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except (OSError, ValueError, IndexError):
            continue
    return out


def start_run(tmp_path, *extra):
    log = tmp_path / "run.mcap"
    # TMPDIR: CPU reservations of this run's own (helisitl/run/placement.py), not shared with parallel tests
    proc = subprocess.Popen([sys.executable, "-m", "helisitl.run.cli", "run", "--scenario", "hover", "--duration",
                             "600", "--log", str(log), *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True, env=dict(os.environ, TMPDIR=str(tmp_path)))  # fmt: skip
    return proc, log


def cpus_of(pid: int) -> set[frozenset]:
    """The CPU sets of every thread of ``pid``."""
    out = set()
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            out.add(frozenset(os.sched_getaffinity(int(task.name))))
        except OSError:
            continue
    return out


def wait_for_simulator(proc, timeout=120.0) -> dict[int, str]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        kids = children_of(proc.pid)
        if any("simulator.process" in c for c in kids.values()):
            time.sleep(5.0)  # let it fly a little (its start-up alone takes 1-3 s on a loaded 2-core machine)
            return children_of(proc.pid)
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.2)
    raise AssertionError("the simulator never started")


def wait_for_flight(proc, log: Path, messages: int = 2000, timeout: float = 120.0) -> dict[int, str]:
    """The launcher's children once the log holds ``messages`` (the simulator is flying)."""
    kids = wait_for_simulator(proc)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            if log.exists() and count_messages(log, at_most=messages) >= messages:
                return kids
        except Exception:  # noqa: BLE001 - a file being written may end in the middle of a record
            pass
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.5)
    raise AssertionError(f"fewer than {messages} messages in {log} after {timeout} s")


def gone(pids, timeout=30.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if not any(Path(f"/proc/{p}").exists() and "zombie" not in _state(p) for p in pids):
            return True
        time.sleep(0.2)
    return False


def _state(pid) -> str:
    try:
        return "zombie" if (Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z") else "alive"
    except OSError:
        return "zombie"


@pytest.mark.timeout(240)
def test_ctrl_c_stops_every_child_and_leaves_a_valid_log(tmp_path):
    proc, log = start_run(tmp_path)
    kids = wait_for_flight(proc, log)  # (5 s after the simulator started, it had not always flown yet)
    placed = {name: cpus_of(pid) for pid, c in kids.items() for name in ("simulator", "autopilot", "logcli")
              if f"{name}" in c}  # fmt: skip
    mains = {name: frozenset(os.sched_getaffinity(pid)) for pid, c in kids.items()
             for name in ("simulator", "autopilot") if f"{name}" in c}  # fmt: skip
    os.killpg(proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C does: the whole process group
    out, err = proc.communicate(timeout=60)
    assert proc.returncode != 0
    assert gone(kids), f"children still running: {kids}"
    with open(log, "rb") as f:  # finished properly: the seeking reader finds the summary
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics.message_count > 1000
    if (
        len(os.sched_getaffinity(0)) >= 2
    ):  # the pair's main threads on one CPU; their zenoh threads, the recorder elsewhere
        assert mains["simulator"] == mains["autopilot"] and len(mains["simulator"]) == 1, (mains, placed)
        pair = mains["simulator"]
        others = [cpus for name in placed for cpus in placed[name] if cpus != pair]
        assert others and all(not (pair & cpus) for cpus in others), placed
        assert placed["logcli"] and pair not in placed["logcli"], placed


@pytest.mark.timeout(240)
def test_a_child_that_dies_fails_the_run_with_its_exit_status(tmp_path):
    proc, log = start_run(tmp_path)
    kids = wait_for_simulator(proc)
    autopilot = next(p for p, c in kids.items() if "autopilot.process" in c)
    os.kill(autopilot, signal.SIGKILL)
    out, err = proc.communicate(timeout=90)
    assert proc.returncode == 1
    assert "autopilot exited with status -9" in err
    assert gone(kids)


FORGED_US = 4_010_126_628_201_134  # the forged SYSTEM_TIME of the fuzzer run whose flight the launcher stopped


def _forge_system_times(port: int, stop) -> int:
    """SYSTEM_TIME at t = 4e12 s to the bridge every 10 ms until ``stop`` is set, from a ground station's ids
    and claiming the simulator's (the bridge drops those); how many datagrams were sent."""
    import socket

    from helisitl.protocol import dialect
    from helisitl.protocol.constants import SIM_COMPID

    mod = dialect.load()
    frames = [bytes(mod.MAVLink_system_time_message(FORGED_US, 0).pack(mod.MAVLink(None, srcSystem=s, srcComponent=c)))
              for s, c in ((77, 1), (255, 190), (1, SIM_COMPID))]  # fmt: skip
    sent = 0
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        while not stop.wait(0.01):
            for frame in frames:
                sock.sendto(frame, ("127.0.0.1", port))
                sent += 1
    return sent


@pytest.mark.timeout(240)
def test_forged_system_times_through_the_bridge_move_no_clock_and_are_counted_in_the_summary(tmp_path, udp_port):
    import threading

    from helisitl.logs.recorder import read_log
    from helisitl.protocol.constants import SIM_COMPID
    from helisitl.protocol.frames import FastReader, LinkCounters

    log = tmp_path / "run.mcap"
    stop, sent = threading.Event(), []
    forger = threading.Thread(target=lambda: sent.append(_forge_system_times(udp_port, stop)))
    forger.start()
    try:
        # paced at real time: the forged frames meet 5 wall seconds of flight (main: "no simulated-time
        # progress for 15.1 s, at t = 4010126628201.134 s")
        args = ["--duration", "5", "--speed", "1", "--udp", f"udpin:127.0.0.1:{udp_port}", "--log", str(log)]
        env = dict(os.environ, TMPDIR=str(tmp_path))
        run = subprocess.run([sys.executable, "-m", "helisitl.run.cli", "run", "--scenario", "hover", *args],
                             capture_output=True, text=True, timeout=200, env=env)  # fmt: skip
    finally:
        stop.set()
        forger.join()
    assert run.returncode == 0, run.stderr[-3000:]
    ignored = int(re.search(r"ignored (\d+) SYSTEM_TIME not from the simulator", run.stdout).group(1))
    reader = FastReader("SYSTEM_TIME", LinkCounters())
    by_topic = {}
    for topic, _, data in read_log(
        log, topics=lambda t: t.startswith("/raw/") and t.endswith("/SYSTEM_TIME"), order="file"
    ):
        by_topic.setdefault(topic, []).append(reader.read(data)[0])
    own = by_topic.pop(f"/raw/1/{SIM_COMPID}/SYSTEM_TIME")
    assert own == sorted(own) and own[-1] <= 5_000_000, "a SYSTEM_TIME not the simulator's under its key"
    forged = sum(len(v) for v in by_topic.values())
    assert set(by_topic) == {"/raw/77/1/SYSTEM_TIME", "/raw/255/190/SYSTEM_TIME"}, set(by_topic)
    # the launcher counted those of the flight; the recorder (complete, or the run fails) logged them all,
    # and those after the simulator's end
    assert 0 < ignored <= forged, (ignored, forged, sent)
    print(f"\nforged: {sent[0]} datagrams sent, {forged} in the log, {ignored} ignored by the launcher's clock")
