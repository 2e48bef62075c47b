"""Long runs stay flat: the launcher of ``heli-sitl run`` (the process itself, its scoring included) keeps its
resident memory after the first simulated minute; bench/soak.py at a tiny size writes honest figures."""

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from helisitl.protocol.constants import SIM_COMPID

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
GROWTH_KB = 8 * 1024  # the launcher's bound after the first simulated minute (it used to score in-process:
# +85 MB at the end of a 180 s hover, ~0.47 GB per 1000 simulated s)
FIRST_MINUTE_NS = 60 * 10**9


def rss_kb(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def wall_ns_at(log: Path, log_time_ns: int) -> int:
    """The wall clock (publish_time: the recorder's reception) of the first simulator ODOMETRY at ``log_time_ns``."""
    with open(log, "rb") as f:
        for _schema, _channel, message in make_reader(f).iter_messages(topics=[f"/raw/1/{SIM_COMPID}/ODOMETRY"]):
            if message.log_time >= log_time_ns:
                return message.publish_time
    raise AssertionError(f"{log} never reaches {log_time_ns * 1e-9:g} s of simulated time")


@pytest.mark.timeout(900)
def test_launcher_memory_flat_after_the_first_minute(tmp_path, hover_run):
    log = tmp_path / "soak.mcap"
    proc = hover_run(180, log)
    samples: list[tuple[int, int]] = []  # (wall ns, VmRSS kB) of the launcher, every 0.2 s to its exit

    def sample():
        while proc.poll() is None:
            kb = rss_kb(proc.pid)
            if kb is not None:
                samples.append((time.time_ns(), kb))
            time.sleep(0.2)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    out, err = proc.communicate(timeout=840)
    sampler.join(5)
    assert proc.returncode == 0, err[-2000:]
    assert "duration 180.000 s" in out, out[-2000:]
    minute = wall_ns_at(log, FIRST_MINUTE_NS)
    at_minute = [kb for t, kb in samples if t >= minute]
    assert len(at_minute) > 20, "too few samples after the first simulated minute"
    growth = max(at_minute) - at_minute[0]
    assert growth <= GROWTH_KB, f"the launcher grew {growth / 1024:.1f} MB after the first simulated minute"


@pytest.mark.timeout(900)
def test_soak_bench_tiny(tmp_path):
    out = tmp_path / "soak"
    done = subprocess.run([sys.executable, str(ROOT / "bench" / "soak.py"), "--hours", str(150 / 3600),
                           "--period", "1", "--out", str(out)], capture_output=True, text=True, timeout=840,
                          env=dict(os.environ, TMPDIR=str(tmp_path)))  # fmt: skip
    assert done.returncode in (0, 1), done.stderr[-3000:]  # 1: a bound exceeded, said in the figures
    figures = json.loads((out / "soak.json").read_text())
    names = {p["name"] for p in figures["processes"]}
    assert {"launcher", "recorder", "autopilot", "simulator", "station", "reader", "udp-client"} <= names, names
    for p in figures["processes"]:
        assert len(p["samples"]) >= (1 if p["name"] == "scoring" else 10), p["name"]  # scoring: a short child
        assert all(s["rss_kb"] > 0 and s["fds"] > 0 and s["threads"] > 0 for s in p["samples"]), p["name"]
    assert figures["simulated_s"] >= 149.0
    assert figures["station"]["updates"] > 0 and figures["reader"]["messages"] > 0
    assert figures["udp_client"]["messages"] > 0
    assert (out / "soak.png").stat().st_size > 1000 and "| launcher |" in (out / "soak.md").read_text()
    assert done.returncode == (0 if figures["within_bounds"] else 1)
