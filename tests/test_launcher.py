"""`heli-sitl run` as a launcher of processes: Ctrl-C and a dying child end the run cleanly."""

import os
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
    os.killpg(proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C does: the whole process group
    out, err = proc.communicate(timeout=60)
    assert proc.returncode != 0
    assert gone(kids), f"children still running: {kids}"
    with open(log, "rb") as f:  # finished properly: the seeking reader finds the summary
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics.message_count > 1000
    if len(os.sched_getaffinity(0)) >= 2:  # the lockstep pair on one CPU, every thread; the recorder elsewhere
        assert placed["simulator"] == placed["autopilot"] and len(placed["simulator"]) == 1, placed
        (pair,) = placed["simulator"]
        assert len(pair) == 1 and all(not (pair & cpus) for cpus in placed["logcli"]), placed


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
