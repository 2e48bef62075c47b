"""A recorder restarted mid-run (``heli-log record --run-id ID --split ...`` killed, then started again) joins the
run and writes new parts after the ones it had; the gap is in the log's metadata, counted exactly in control
frames: the steps a complete log of the same run has between the two recordings."""

import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from helisitl.logs import logread
from helisitl.logs.channels import RECORDER_METADATA
from helisitl.logs.parts import REJOIN_METADATA, parts_of, set_folder
from helisitl.protocol.constants import SIM_COMPID

ODOMETRY = f"/raw/1/{SIM_COMPID}/ODOMETRY"


def recorder_args(launcher_pid: int, timeout: float = 180.0) -> tuple[str, str]:
    """(run id, hub endpoint) from the command line of the launcher's own recorder."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for task in Path(f"/proc/{launcher_pid}/task").iterdir():
            for pid in (task / "children").read_text().split():
                argv = Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").split("\0")
                if "helisitl.logs.logcli" in argv and "--run-id" in argv:
                    return argv[argv.index("--run-id") + 1], argv[argv.index("--connect") + 1]
        time.sleep(0.2)
    raise AssertionError("the launcher started no recorder")


def stamps(path) -> np.ndarray:
    return np.unique(logread.read(path, (ODOMETRY,)).tables[ODOMETRY].column("time_usec"))


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_a_restarted_recorder_joins_and_counts_its_gap_in_control_frames(tmp_path, hover_run):
    whole = tmp_path / "whole.mcap"
    launcher = hover_run(60, whole)
    run_id, endpoint = recorder_args(launcher.pid)
    out = tmp_path / "side.mcap"
    argv = [sys.executable, "-m", "helisitl.logs.logcli", "record", "--run-id", run_id, "--connect", endpoint,
            "--out", str(out), "--split", "3s", "--meta", "dt=0.004", "--stop-when-gone", "launcher"]  # fmt: skip
    first = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 300
    while len(parts_of(set_folder(out))) < 3 and time.monotonic() < deadline:  # a few simulated seconds in
        time.sleep(0.2)
    first.send_signal(signal.SIGKILL)
    first.wait()
    killed_parts = parts_of(set_folder(out))
    time.sleep(2.0)
    second = subprocess.run(argv, capture_output=True, text=True, timeout=600)
    _out, err = launcher.communicate(timeout=600)
    assert launcher.returncode == 0, err[-2000:]
    assert second.returncode == 3 and "LOST" in second.stderr, second.stderr[-2000:]  # a gap is loss, said so
    paths = parts_of(set_folder(out))
    assert paths[: len(killed_parts)] == killed_parts and len(paths) > len(killed_parts) + 1  # new parts after
    log = logread.read(paths[0].parent, (ODOMETRY,))
    rejoin = log.metadata[REJOIN_METADATA]
    after, first_us, missing = int(rejoin["after_us"]), int(rejoin["first_us"]), int(rejoin["missing_steps"])
    complete = stamps(whole)
    assert missing > 0 and missing == np.count_nonzero((complete > after) & (complete < first_us))
    side = stamps(paths[0].parent)
    assert not np.isin(complete[(complete > after) & (complete < first_us)], side).any()
    assert int(log.metadata[RECORDER_METADATA]["lost_steps"]) == missing  # the summary counts the gap, only it
