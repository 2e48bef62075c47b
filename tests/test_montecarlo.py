"""heli-sitl montecarlo: intervals, exact metrics, independence of where runs execute.

Short runs only (a few seeds, 11-12 s so the 10 s settling leaves a tail to score).
"""

import json
import math
import os
import re
import shlex
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from helisitl.analysis import metrics, online_metrics
from helisitl.run import cli, executors, inprocess, montecarlo, scenario
from helisitl.run.montecarlo import Spec, wilson

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "bench"))
import numpy_loop  # noqa: E402

VARY = {"mass_factor": (0.9, 1.1), "inertia_factor": (0.9, 1.1), "d1_scale": (0.5, 1.5), "offset_Z": (-1.0, 1.0)}


@pytest.fixture(scope="module")
def paper():
    return scenario.load("paper")


def spec_of(sc, duration=11.0, vary=VARY, controller="proposed"):
    return Spec(sc.raw, sc.source, duration, controller, tuple((k, *vary[k]) for k in sorted(vary)))


def record(seed, outside_axes=(), lost=False):
    """A synthetic run record: time outside the bound on ``outside_axes`` only."""
    m = {"lost": lost, "duration_s": 1.0, "max_abs_position_m": [1.0, 1.0, 1.0], "max_thrust_N": 1.0}
    for axis in metrics.AXES:
        out = axis in outside_axes
        m[axis] = {"max_abs_error": 0.1, "rms_error": 0.05, "convergence_time_s": 1.0,
                   "violation_time_s": 0.5 if out else 0.0, "min_margin": -0.2 if out else 1.0}  # fmt: skip
    return {"seed": seed, "params": {}, "metrics": m, "steps": 1000}


def test_wilson_interval_matches_known_values():
    lo, hi = wilson(0, 1000)
    assert lo == 0.0 and hi == pytest.approx(3.841459 / (1000 + 3.841459), rel=1e-6)  # z^2 / (n + z^2)
    lo, hi = wilson(50, 100)
    assert (lo, hi) == pytest.approx((0.40383, 0.59617), abs=1e-5)
    lo, hi = wilson(1, 10)
    assert (lo, hi) == pytest.approx((0.017876, 0.40415), abs=1e-5)


def test_summary_of_a_synthetic_batch_counts_what_was_put_in(paper):
    # 200 runs: 20 outside on X, 5 more outside on X and theta, 2 lost, 1 that raised
    recs = [record(s) for s in range(1, 173)]
    recs += [record(s, ("X",)) for s in range(173, 193)]
    recs += [record(s, ("X", "theta")) for s in range(193, 198)]
    recs += [record(198, lost=True), record(199, lost=True), {"seed": 200, "params": {}, "error": "boom", "steps": 0}]
    s = montecarlo.summarise(recs, spec_of(paper), "paper", requested=200)
    assert s["runs_scored"] == 199 and [f["seed"] for f in s["failed"]] == [200] and s["diverged"] == [198, 199]
    assert s["axes"]["X"]["violations"] == 27 and s["axes"]["X"]["ci95"] == pytest.approx(wilson(27, 199))
    assert s["axes"]["theta"]["violations"] == 7 and s["axes"]["Y"]["violations"] == 2
    assert s["any_axis"]["violations"] == 27
    assert s["worst"][0]["seed"] == 200 and {w["seed"] for w in s["worst"][1:3]} == {198, 199}
    assert s["axes"]["X"]["min_margin"]["min"] == -0.2


@pytest.mark.parametrize("rate_hz", [None, 1000, 500])
def test_online_metrics_equal_metrics_compute_of_the_logged_run(paper, rate_hz):
    """At the scenario's control rate (250 Hz: frames of 4 plant steps), at every plant step and at 2
    steps a frame: the in-loop metrics are compute()'s contract keys on the in-process log (one row
    per frame)."""
    raw = paper.raw if rate_hz is None else {**paper.raw, "run": {**paper.raw["run"], "control_rate_hz": rate_hz}}
    base = scenario.from_dict(raw, paper.source)
    spec = Spec(raw, paper.source, 11.5, "proposed", tuple((k, *VARY[k]) for k in sorted(VARY)))
    runner = montecarlo.Runner(spec)
    for seed in (3, 8):
        rec = runner.run(seed)
        sc = montecarlo.perturbed(base, montecarlo.draw(seed, spec.vary_dict()))
        log = inprocess.run(sc, duration=11.5, seed=seed)
        assert rec["metrics"] == online_metrics.contract(metrics.compute(inprocess.series_from_runlog(log)))
        assert log.dt == sc.control_dt_us * 1e-6 and rec["steps"] == int(round(11.5 / sc.dt))


def test_contract_covers_the_metrics_json_keys_montecarlo_reports():
    keys = {"duration_s", "lost", "max_thrust_N", "max_torque_Nm", "hodo_rms_error"}
    assert keys <= set(online_metrics.TOP_KEYS)
    assert set(online_metrics.AXIS_KEYS) == {"max_abs_error", "rms_error", "convergence_time_s", "violation_time_s",
                                             "min_margin"}  # fmt: skip


def test_online_metrics_of_a_lost_run_equal_metrics_compute(paper):
    # d2 x 12 tumbles the vehicle within seconds: the run stops inside a frame
    spec = spec_of(paper, duration=11.0, vary={"d2_scale": (12.0, 12.0)})
    rec = montecarlo.Runner(spec).run(1)
    sc = montecarlo.perturbed(paper, montecarlo.draw(1, spec.vary_dict()))
    log = inprocess.run(sc, duration=11.0, seed=1)
    assert log.lost and rec["metrics"]["lost"] and rec["steps"] < 11000
    assert rec["metrics"] == online_metrics.contract(metrics.compute(inprocess.series_from_runlog(log)))


def test_results_do_not_depend_on_jobs_or_on_a_dask_cluster(paper):
    distributed = pytest.importorskip("distributed")
    spec, seeds = spec_of(paper), [1, 2, 3, 4]
    results = {}
    for name, go in (("here", lambda cb: executors.run_here(spec, seeds, cb)),
                     ("2 jobs", lambda cb: executors.run_local(spec, seeds, 2, cb))):  # fmt: skip
        got = []
        go(got.append)
        results[name] = sorted(got, key=lambda r: r["seed"])
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:  # fmt: skip
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        got = []
        executors.run_dask(spec, seeds, cluster.scheduler_address, got.append)
        results["dask"] = sorted(got, key=lambda r: r["seed"])
    assert all("metrics" in r for r in results["here"])
    assert results["here"] == results["2 jobs"] == results["dask"]


def test_replayed_worst_seed_reproduces_its_metrics_exactly(tmp_path, capsys):
    out = tmp_path / "mc"
    args = ["montecarlo", "--scenario", "paper", "--seeds", "1-3", "--duration", "11", "--jobs", "2", "--out", str(out)]
    for key, (lo, hi) in VARY.items():
        args += ["--vary", f"{key}={lo}:{hi}"]
    assert cli.main(args) == 0
    summary = json.loads((out / "summary.json").read_text())
    worst = summary["worst"][0]
    assert summary["worst_log"]["replay_metrics_equal"] is True
    assert (out / summary["worst_log"]["path"]).stat().st_size > 0
    assert all((out / name).exists() for name in summary["histograms"]) and (out / "report.md").exists()
    replay = shlex.split(worst["replay"])[1:]
    replay[replay.index("--metrics-json") + 1] = str(tmp_path / "replay.json")
    cli.main(replay)
    assert online_metrics.contract(json.loads((tmp_path / "replay.json").read_text())) == worst["metrics"]


def test_a_diverging_run_is_counted_and_the_batch_goes_on(paper):
    # the torque disturbance d2 x 10 tumbles the vehicle within seconds; x 6 does not
    spec = spec_of(paper, duration=11.0, vary={"d2_scale": (1.0, 12.0)})
    got = []
    executors.run_here(spec, list(range(1, 21)), got.append)
    s = montecarlo.summarise(got, spec, "paper", requested=20)
    assert len(got) == 20 and 0 < len(s["diverged"]) < 20
    assert all(got[i - 1]["params"]["d2_scale"] > 6.0 for i in s["diverged"])
    assert all(s["axes"][a]["violations"] >= len(s["diverged"]) for a in metrics.AXES)


def test_bad_arguments_get_clear_errors(capsys):
    assert cli.main(["montecarlo", "--controller", "nope", "--seeds", "2"]) == 2
    assert "unknown controller 'nope'" in capsys.readouterr().err
    assert cli.main(["montecarlo", "--vary", "mass=0.9:1.1", "--seeds", "2"]) == 2
    assert "unknown key 'mass'" in capsys.readouterr().err
    assert cli.main(["montecarlo", "--vary", "mass_factor=1.1:0.9", "--seeds", "2"]) == 2
    assert "LOW <= HIGH" in capsys.readouterr().err


def test_ctrl_c_stops_every_worker_and_still_writes_the_summary(tmp_path):
    out = tmp_path / "mc"
    cmd = [sys.executable, "-m", "helisitl.run.cli", "montecarlo", "--seeds", "400", "--duration", "11", "--jobs", "2",
           "--out", str(out)]  # fmt: skip
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, stdout=subprocess.PIPE, start_new_session=True, text=True)
    deadline = time.monotonic() + 240
    while not (out / "runs.json").exists() and time.monotonic() < deadline:
        line = proc.stderr.readline()  # the progress bar (redrawn at most every 0.1 s): the first runs done
        done = re.search(r"\| *(\d+)/400", line)
        if done and int(done.group(1)) >= 4:
            break
    os.killpg(proc.pid, signal.SIGINT)  # as a terminal's Ctrl-C: the whole process group
    _out, _err = proc.communicate(timeout=120)
    assert proc.returncode == 130
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] and 0 < summary["runs_finished"] < 400
    time.sleep(0.5)
    with pytest.raises(ProcessLookupError):
        os.killpg(proc.pid, 0)  # no worker left in the group


def test_numpy_baseline_follows_the_compiled_loop(paper):
    """bench/numpy_loop.py is the same equations: 3 s agree within the loop's float sensitivity."""
    a = numpy_loop.run(paper, 3.0)
    b = inprocess.run(paper, duration=3.0).meas.astype(np.float64)
    assert np.max(np.abs(a[:, 0:3] - b[:, 0:3])) <= 1e-5  # positions (float32 on the wire)
    assert np.max(np.abs(a[:, 3:6] - b[:, 3:6])) <= 1e-6  # velocities (b is a float32 log)
    assert np.max(np.abs(a[:, 6:12] - b[:, 6:12])) <= 1e-6  # angles and rates, rad
    assert math.isfinite(float(np.sum(a)))
