"""The paper scenario in one process meets the foundation issue's acceptance figures."""

import os
import subprocess
import sys

import numpy as np
import pytest

from helisitl.analysis import metrics
from helisitl.run import inprocess, scenario
from helisitl.run.cli import ABLATIONS

HOVER_WEIGHT = 880.0 * 9.8  # true mass (E22)


@pytest.fixture(scope="module")
def paper():
    return scenario.load("paper")


@pytest.fixture(scope="module")
def paper_metrics(paper):
    return metrics.compute(inprocess.series_from_runlog(inprocess.run(paper)))


def test_no_time_outside_any_bound(paper_metrics):
    for axis in metrics.AXES:
        assert paper_metrics[axis]["violation_time_s"] == 0.0, axis
        assert paper_metrics[axis]["min_margin"] > 0.0, axis


def test_position_converges_fast_and_tracks_tightly(paper_metrics):
    for axis in ("X", "Y", "Z"):
        m = paper_metrics[axis]
        assert m["convergence_time_s"] <= 1.5, axis
        assert m["max_abs_error"] <= 0.08, axis
        assert m["rms_error"] <= 0.025, axis


def test_thrust_peak_stays_below_three_hover_weights(paper_metrics):
    assert paper_metrics["max_thrust_N"] <= 3.0 * HOVER_WEIGHT


def test_hodo_estimates_the_lumped_disturbance(paper_metrics):
    d1 = paper_metrics["hodo_rms_error"]["d1"]
    assert d1[0] <= 0.05 and d1[2] <= 0.05


@pytest.mark.parametrize("seed", [2, 17, 42])
def test_other_seeds_stay_inside_the_bounds(paper, seed):
    m = metrics.compute(inprocess.series_from_runlog(inprocess.run(paper, seed=seed)))
    assert sum(m[a]["violation_time_s"] for a in metrics.AXES) == 0.0
    assert not m["lost"]


def test_ablations_reproduce_table_3_ordering(paper):
    res = {name: metrics.compute(inprocess.series_from_runlog(inprocess.run(paper.with_gains(**kw))))
           for name, kw in ABLATIONS.items()}  # fmt: skip
    pos_violation = {n: sum(m[a]["violation_time_s"] for a in ("X", "Y", "Z")) for n, m in res.items()}
    # without HODO the vehicle is lost or leaves its bounds
    assert res["without HODO"]["lost"] or pos_violation["without HODO"] > 1.0
    # without SPA it leaves the position bounds
    assert pos_violation["without SPA"] > 1.0
    # without FLS little changes
    assert pos_violation["without FLS"] == 0.0
    assert res["without FLS"]["X"]["max_abs_error"] <= 1.5 * res["proposed"]["X"]["max_abs_error"]


def test_compiled_and_interpreted_builds_agree_bit_for_bit(paper, tmp_path):
    """HELI_NO_JIT=1 runs the same functions as plain Python: the same floats come out."""
    code = ("import numpy as np, sys; from helisitl.run import inprocess, scenario; "
            "log = inprocess.run(scenario.load('paper'), duration=0.3); np.save(sys.argv[1], log.meas)")  # fmt: skip
    out = tmp_path / "nojit.npy"
    env = dict(os.environ, HELI_NO_JIT="1")
    subprocess.run([sys.executable, "-c", code, str(out)], check=True, env=env, timeout=300)
    assert np.array_equal(np.load(out), inprocess.run(paper, duration=0.3).meas)
