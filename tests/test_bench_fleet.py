"""bench/fleet.py at a tiny size: N = 1 and 2 vehicles in one world, each run's figures present and consistent
(its speed is the bench's to report, not a test's)."""

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench" / "fleet.py"


def _positive(value) -> bool:
    return isinstance(value, float) and math.isfinite(value) and value > 0


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_bench_fleet_tiny(tmp_path):
    out = tmp_path / "fleet.json"
    done = subprocess.run([sys.executable, str(BENCH), "--vehicles", "1,2", "--duration", "2", "--json", str(out)],
                          capture_output=True, text=True, timeout=540)  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    figures = json.loads(out.read_text())
    assert [r["vehicles"] for r in figures["runs"]] == [1, 2] and figures["duration_s"] == 2.0
    for run in figures["runs"]:
        n = run["vehicles"]
        assert run["exit"] == 0 and run["frames"] == 2 * 250, run
        assert _positive(run["rtf"]) and run["vehicle_s_per_wall_s"] == pytest.approx(n * run["rtf"], rel=0.01)
        cpu = run["cpu_us_per_frame"]
        assert {"simulator", "autopilot", "recorder", "launcher"} <= set(cpu), cpu
        assert _positive(cpu["simulator"]["main_us"]) and run["autopilot_us_per_vehicle_frame"] >= 0  # (ticks of 10 ms)
    assert "veh-s/s" in done.stdout and len(done.stdout.strip().splitlines()) == 4  # the title, head and 2 rows
