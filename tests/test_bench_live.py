"""bench/live.py at a tiny size: its figures are well-formed and the claims that do not hang on the wall clock
hold (metrics equal, no frame lost, every client subscribed and receiving, the paused one stopped)."""

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench" / "live.py"


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_bench_live_tiny(tmp_path):
    out = tmp_path / "live.json"
    args = ["--duration", "15", "--clients", "2", "--pause", "1", "--rounds", "2", "--json", str(out)]
    done = subprocess.run([sys.executable, str(BENCH), *args], capture_output=True, text=True, timeout=540)
    assert done.returncode in (0, 1), done.stderr[-2000:]
    figures = json.loads(out.read_text())
    runs, verdicts, rounds = figures["runs"], figures["verdicts"], figures["rounds"]
    assert set(runs) == {"none", "clients", "paused"} and len(rounds) == 2 and runs["none"] == rounds[0]["none"]
    for run in runs.values():
        assert isinstance(run["rtf"], float) and math.isfinite(run["rtf"]) and run["rtf"] > 0, run["kind"]
        assert run["loss"]["lost"] == run["loss"]["lost_steps"] == run["loss"]["write_errors"] == 0, run["loss"]
    assert [r["clients"] for r in runs.values()] == [0, 2, 1]
    assert verdicts["clients_subscribed"], {k: r["ready"] for k, r in runs.items()}
    received = {k: [(c["messages"], c["topics"]) for c in r["received"]] for k, r in runs.items()}
    assert all(m > 0 and topics > 10 for got in received.values() for m, topics in got), received
    assert runs["paused"]["stopped_s"] >= 0.9 or runs["paused"]["ended_while_stopped"]
    assert verdicts["metrics_equal"] and verdicts["no_frame_lost"]
    # the real-time factor's 5 % is a wall-clock claim on a shared machine: reported, and the exit status says it
    ratios = [pair["clients"]["rtf"] / pair["none"]["rtf"] for pair in rounds]
    assert verdicts["rtf_ratios"] == pytest.approx(ratios) and verdicts["rtf_ratio"] == pytest.approx(sum(ratios) / 2)
    assert all(json.dumps(pair[k]["metrics"]) == json.dumps(runs["none"]["metrics"]) for pair in rounds for k in pair)
    assert (done.returncode == 0) == verdicts["rtf_within_5pct"]
    assert "rtf with clients / none" in done.stdout and "metrics_equal: True" in done.stdout
