"""bench/lockstep_line.py at a tiny size: every channel measured, the paper run over the local line with its
frame broken down, its metrics equal to the in-process run's (its speed is the bench's to report, not a test's)."""

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench" / "lockstep_line.py"


def _positive(value) -> bool:
    return isinstance(value, float) and math.isfinite(value) and value > 0


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_bench_lockstep_line_tiny(tmp_path):
    out = tmp_path / "line.json"
    done = subprocess.run([sys.executable, str(BENCH), "--n", "100", "--no-zenoh", "--runs", "1", "--duration", "1",
                           "--json", str(out)], capture_output=True, text=True, timeout=540)  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    figures = json.loads(out.read_text())
    assert set(figures["channels"]) == {"unix_dgram", "unix_seqpacket", "pipe", "local_line"}
    for name, channel in figures["channels"].items():
        assert _positive(channel["p50_us"]) and channel["p99_us"] >= channel["p50_us"], name
        assert len(channel["load"]) == 3
    (run,) = figures["paper"]["runs"]
    assert run["exit"] == 0 and run["line"] == "local", run
    assert run["metrics_equal_in_process"], "the paper run over the local line left the in-process metrics"
    assert _positive(run["rtf"]) and _positive(run["frame_us"]) and _positive(run["round_trip_us_per_frame"])
    parts = run["breakdown_us"]
    assert set(parts) == {"simulator_own", "autopilot_to_answer", "autopilot_after_answer", "round_trip_rest"}
    assert _positive(parts["autopilot_to_answer"]) and _positive(parts["autopilot_after_answer"]), parts
    assert run["round_trip_over_raw"] == pytest.approx(
        run["round_trip_us_per_frame"] / figures["channels"]["local_line"]["p50_us"], rel=0.01
    )
    assert "median: x" in done.stdout and "x the raw local line" in done.stdout
