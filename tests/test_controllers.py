"""The controllers of Table 3 and the PID baseline: each flies, each observer converges,
the PID tuning procedure is deterministic, the names select what they say."""

import math

import numpy as np
import pytest

from autopilot.laws import ftdo, ndo, registry
from autopilot.laws import gains as gains_mod
from autopilot.paper import hodo
from helisitl.analysis import metrics
from helisitl.run import compare, inprocess, scenario, tune

# the SPA+DSC reference the errors are measured against starts 1 m away (E24): "converged" = every
# position error below the metric's tolerance (0.1 m) from some time within the first 10 s on
CONVERGING = tuple(n for n in registry.NAMES if n != "no_hodo")


@pytest.fixture(scope="module")
def paper():
    return scenario.load("paper")


def _metrics(sc, duration, seed=1):
    return metrics.compute(inprocess.series_from_runlog(inprocess.run(sc, duration=duration, seed=seed)))


@pytest.fixture(scope="module")
def calm_hover():
    """The hover scenario without any disturbance: no d1, d2, diffusion or model error."""
    sc = scenario.load("hover")
    raw = dict(sc.raw)
    raw["disturbance"] = {"d1": ["0", "0", "0"], "d2": ["0", "0", "0"], "gv": [0.0] * 5, "gmu": [0.0] * 3}
    raw["vehicle"] = dict(raw["vehicle"], uncertainty=0.0)
    raw["initial"] = {"position": [0.0, 0.0, -10.0]}
    return scenario.from_dict(raw, "calm-hover")


@pytest.mark.parametrize("name", registry.NAMES)
def test_each_controller_holds_a_hover_without_disturbance(calm_hover, name):
    m = _metrics(calm_hover.with_controller(name), duration=20.0)
    assert not m["lost"]
    for axis in ("X", "Y", "Z"):
        assert m[axis]["max_abs_error"] < 0.01, (axis, m[axis])  # after 10 s
    for axis in ("phi", "theta", "psi"):
        assert m[axis]["max_abs_error"] < 0.1, (axis, m[axis])  # deg


@pytest.mark.parametrize("name", CONVERGING)
def test_each_controller_converges_on_the_first_10_s_of_the_paper_scenario(paper, name):
    m = _metrics(paper.with_controller(name), duration=10.0)
    assert not m["lost"]
    for axis in ("X", "Y", "Z"):
        conv = m[axis]["convergence_time_s"]
        assert conv is not None and conv < 10.0, (name, axis, conv)


def test_without_an_observer_the_position_does_not_converge_but_stays_bounded(paper):
    # Table 3 "without HODO": no convergence time (the lumped disturbance is not compensated)
    m = _metrics(paper.with_controller("no_hodo"), duration=10.0)
    assert not m["lost"]
    assert any(m[a]["convergence_time_s"] is None for a in ("X", "Y", "Z"))
    assert max(m[a]["max_abs_error"] or 0.0 for a in ("X", "Y", "Z")) < 2.0


def _observe(kind, t_end=12.0, dt=1e-3, disturbance=lambda t: 2.0 + 0.5 * math.sin(0.3 * t)):
    """Observer of x' = u + D(t) with a known input u; worst |D_hat - D| over the last 4 s."""
    state = np.zeros(hodo.MAX_ORDER)
    k = np.array([2.0, 2.0, 0.0, 0.0])
    lam = ndo.FIELDS["ndo_l1"]
    x = 0.3
    if kind == "hodo":
        hodo.initialise(state, 0, 2, k, x)
    elif kind == "ndo":
        ndo.initialise(state, 0, lam, x)
    else:
        ftdo.initialise(state, 0, x)
    worst = 0.0
    for step in range(int(t_end / dt)):
        t = step * dt
        u = -0.5 * x + math.cos(1.3 * t)
        if kind == "hodo":
            est = hodo.estimate(state, 0, 0, k, x)
            hodo.advance(state, 0, 2, k, x, u, 0.0, dt)
        elif kind == "ndo":
            est = ndo.estimate(state, 0, lam, x)
            ndo.advance(state, 0, lam, x, u, 0.0, dt)
        else:
            est = ftdo.estimate(state, 0)
            f = ftdo.FIELDS
            ftdo.advance(state, 0, f["ftdo_l11"], f["ftdo_l12"], f["ftdo_a"], f["ftdo_b"], x, u, 0.0, dt)
        if t >= t_end - 4.0:
            worst = max(worst, abs(est - disturbance(t)))
        x += (u + disturbance(t)) * dt
    return worst


@pytest.mark.parametrize("kind", ["hodo", "ndo", "ftdo"])
def test_observers_converge_on_a_constant_disturbance(kind):
    assert _observe(kind, t_end=20.0, disturbance=lambda t: 3.0) < 1e-5


@pytest.mark.parametrize("kind", ["hodo", "ndo", "ftdo"])
def test_observers_track_a_drifting_disturbance(kind):
    # D = 2 + 0.5 sin(0.3 t): the NDO lags by about D'/L = 0.15/2.9 (no derivative estimate)
    assert _observe(kind) < 0.06


def test_only_the_hodo_is_unbiased_on_a_ramp():
    # "an unbiased estimate of the time derivatives" (Sec. 5): D = 1 + 0.2 t; the NDO lags by
    # D'/L, the FTDO (no derivative state) by about D' l1/l2
    ramp = lambda t: 1.0 + 0.2 * t  # noqa: E731
    assert _observe("hodo", t_end=20.0, disturbance=ramp) < 1e-3
    assert _observe("ndo", t_end=20.0, disturbance=ramp) == pytest.approx(0.2 / ndo.FIELDS["ndo_l1"], rel=0.05)
    assert _observe("ftdo", t_end=20.0, disturbance=ramp) > 0.02


def test_observer_gains_share_the_hodo_bandwidth():
    paper_k1, paper_k2 = [2.0, 2.0], [1.5, 4.0]
    assert ndo.FIELDS["ndo_l1"] == pytest.approx(ndo.hodo_bandwidth(paper_k1), rel=1e-3)
    assert ndo.FIELDS["ndo_l2"] == pytest.approx(ndo.hodo_bandwidth(paper_k2), rel=1e-3)
    for loop, k in (("1", paper_k1), ("2", paper_k2)):
        w = ndo.hodo_bandwidth(k)
        l1, l2 = ftdo.FIELDS[f"ftdo_l{loop}1"], ftdo.FIELDS[f"ftdo_l{loop}2"]
        # linear limit l2 / (s^2 + l1 s + l2) has the same -3 dB bandwidth w
        s = 1j * w
        assert abs(l2 / (s * s + l1 * s + l2)) == pytest.approx(1 / math.sqrt(2), rel=1e-3)


def test_pid_tuning_procedure_is_deterministic(paper):
    kwargs = dict(duration=12.0, seeds=(1,), n_random=3, rounds=1, rng_seed=7)  # scored after 10 s
    a = tune.tune(paper, **kwargs)
    b = tune.tune(paper, **kwargs)
    assert a[0] == b[0] and a[1] == b[1]
    assert [h[2] for h in a[2]] == [h[2] for h in b[2]]
    assert math.isfinite(a[1]) and a[1] <= a[2][0][2]  # never worse than the start


def test_controller_name_selects_law_and_observer(paper):
    assert paper.controller_name == "proposed" and registry.name_of(paper.gains) == "proposed"
    pid = paper.with_controller("pid")
    assert pid.gains.law == registry.LAW_PID and registry.name_of(pid.gains) == "pid"
    back = pid.with_controller("no_fls").with_controller("proposed")
    assert all(np.array_equal(a, b) for a, b in zip(back.gains, paper.gains, strict=True))  # it sets every selector
    raw = dict(paper.raw, run=dict(paper.raw["run"], controller="ftdo"))
    assert scenario.from_dict(raw).gains.observer == registry.OBSERVER_FTDO
    with pytest.raises(scenario.ScenarioError, match="run.controller"):
        scenario.from_dict(dict(paper.raw, run=dict(paper.raw["run"], controller="lqr")))
    with pytest.raises(scenario.ScenarioError, match="unknown controller"):
        paper.with_controller("lqr")


def test_the_file_parser_keeps_the_controller_name_as_plain_data(paper):
    from helisitl.core import scenario as core_scenario

    data = core_scenario.from_dict(dict(paper.raw, run=dict(paper.raw["run"], controller="pid")))
    assert data.controller_name == "pid" and "pid" not in data.controller  # the name, beside the [controller] table
    with pytest.raises(core_scenario.ScenarioError, match="run.controller"):
        core_scenario.from_dict(dict(paper.raw, run=dict(paper.raw["run"], controller=3)))
    # heli-autopilot's own half: --controller overrides the file's name
    assert gains_mod.from_scenario(data, controller="ndo").observer == registry.OBSERVER_NDO
    assert gains_mod.from_scenario(data).law == registry.LAW_PID


def test_score_penalises_what_the_report_shows(paper):
    m = _metrics(paper, duration=12.0)
    worse = dict(m, lost=True)
    assert compare.score(worse) > compare.score(m) + 999


@pytest.mark.parametrize("name", ["ndo", "ftdo", "pid"])
def test_compiled_and_interpreted_builds_agree_for_the_new_controllers(paper, name, tmp_path):
    import os
    import subprocess
    import sys

    code = ("import numpy as np, sys; from helisitl.run import inprocess, scenario; "
            f"log = inprocess.run(scenario.load('paper').with_controller('{name}'), duration=0.3); "
            "np.save(sys.argv[1], np.hstack((log.meas, log.cmd)))")  # fmt: skip
    out = tmp_path / "nojit.npy"
    subprocess.run([sys.executable, "-c", code, str(out)], check=True, env=dict(os.environ, HELI_NO_JIT="1"),
                   timeout=300)  # fmt: skip
    log = inprocess.run(paper.with_controller(name), duration=0.3)
    assert np.array_equal(np.load(out), np.hstack((log.meas, log.cmd)))
