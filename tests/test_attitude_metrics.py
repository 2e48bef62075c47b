"""The attitude metrics on constructed signals, the controller rate of the in-process loop, and
the acceptance figures of the roll fix on three seeds (short runs where the figure allows)."""

import math

import numpy as np
import pytest

from helisitl.analysis import metrics
from helisitl.run import inprocess, scenario
from helisitl.run.scenario import ScenarioError

DT = 0.001
HOVER_WEIGHT = 880.0 * 9.8  # true mass (E22)


def _series(n, angles, rates=None, torque=None, z3=None):
    t = np.arange(n) * DT
    state = np.zeros((n, 6))
    state[:, 3:6] = angles
    ref = state.copy()
    return {
        "t": t, "dt": DT, "state": state, "ref": ref, "low": state - 1.0, "up": state + 1.0,
        "thrust": np.full(n, 9000.0), "torque": np.zeros((n, 3)) if torque is None else torque,
        "d1_hat": np.zeros((n, 3)), "d2_hat": np.zeros((n, 3)), "d1_lumped": np.zeros((n, 3)),
        "d2_lumped": np.zeros((n, 3)), "rates": np.zeros((n, 3)) if rates is None else rates,
        "z3": np.zeros((n, 3)) if z3 is None else z3, "pos_c": np.zeros((n, 3)), "pos_d": np.zeros((n, 3)),
        "torque_max": 20000.0,
    }  # fmt: skip


@pytest.mark.parametrize("freq, amp", [(1.27, 3.0), (0.43, 0.5), (7.9, 0.05)])
def test_dominant_oscillation_reads_frequency_and_amplitude(freq, amp):
    t = np.arange(0.0, 60.0, DT)
    rng = np.random.default_rng(0)
    slow = 5.0 * np.sin(0.1 * t) + 2.0 * np.cos(0.02 * t)  # trajectory-like content below 0.2 Hz
    x = slow + amp * np.sin(2 * math.pi * freq * t + 0.3) + 0.01 * amp * rng.standard_normal(t.size)
    f, a = metrics.dominant_oscillation(x, DT)
    assert f == pytest.approx(freq, abs=0.02)
    assert a == pytest.approx(amp, rel=0.03)


def test_spectrum_peak_sits_at_the_sinusoid():
    t = np.arange(0.0, 20.0, DT)
    f, amp = metrics.spectrum(2.0 * np.sin(2 * math.pi * 3.0 * t), DT)
    k = int(np.argmax(amp))
    assert f[k] == pytest.approx(3.0, abs=0.05)
    assert amp[k] == pytest.approx(2.0, rel=0.16)  # Hann scalloping loss at most 15 %


def test_angle_metrics_on_a_constructed_roll_oscillation():
    n = 40_000  # 40 s
    t = np.arange(n) * DT
    phi = np.radians(2.0) * np.sin(2 * math.pi * 1.5 * t)
    angles = np.column_stack((phi, np.zeros(n), np.zeros(n)))
    rates = np.column_stack((np.gradient(phi, DT), np.zeros(n), np.zeros(n)))
    torque = np.zeros((n, 3))
    torque[:300, 1] = 20000.0  # at the limit for 0.3 s of start-up
    torque[10_000:10_050, 0] = -20000.0  # and 50 ms later on
    torque[:, 2] = 1000.0
    z3 = np.column_stack((np.full(n, math.radians(0.5)), np.zeros(n), np.zeros(n)))
    s = _series(n, angles, rates, torque, z3)
    s["ref"][:, 3] = 0.0  # Omega_r = 0: the error is the oscillation itself
    m = metrics.compute(s)
    assert m["phi"]["oscillation"]["frequency_hz"] == pytest.approx(1.5, abs=0.02)
    assert m["phi"]["oscillation"]["amplitude_deg"] == pytest.approx(2.0, rel=0.03)
    assert m["phi"]["rms_error"] == pytest.approx(2.0 / math.sqrt(2), rel=1e-2)
    assert m["phi"]["rate_rms_deg_s"] == pytest.approx(2 * math.pi * 1.5 * 2.0 / math.sqrt(2), rel=1e-2)
    assert m["phi"]["vs_delta3"]["rms_error"] == pytest.approx(0.5)
    assert m["theta"]["torque_at_limit_s"] == pytest.approx(0.3)
    assert m["theta"]["torque_at_limit_after_startup_s"] == 0.0
    assert m["phi"]["torque_at_limit_after_startup_s"] == pytest.approx(0.05)
    assert m["psi"]["torque_rms_Nm"] == pytest.approx(1000.0)
    # the contract keys are still there
    for key in ("max_abs_error", "rms_error", "convergence_time_s", "violation_time_s", "min_margin"):
        assert key in m["phi"]


def test_position_errors_against_spa_output_and_desired():
    n = 20_000
    s = _series(n, np.zeros((n, 3)))
    s["pos_c"][:, 0] = 0.3
    s["pos_d"][:, 1] = -2.0
    m = metrics.compute(s)
    assert m["X"]["vs_spa"]["max_abs_error"] == pytest.approx(0.3)
    assert m["Y"]["vs_desired"]["max_abs_error"] == pytest.approx(2.0)
    assert m["Z"]["vs_spa"]["rms_error"] == 0.0


def test_control_rate_key_is_validated():
    sc = scenario.load("paper")
    assert sc.control_rate_hz == sc.raw["run"]["control_rate_hz"]  # the shipped frame rate, as the file says
    assert sc.with_control_rate(250).control_every == 4
    assert sc.with_control_rate(1000).control_every == 1
    with pytest.raises(ScenarioError, match="control_rate_hz"):
        sc.with_control_rate(300)  # 1000/300 is not whole
    with pytest.raises(ScenarioError, match="control_rate_hz"):
        sc.with_control_rate(2000)
    raw = dict(sc.raw)
    raw["run"] = dict(raw["run"], control_rate_hz=200.0)
    assert scenario.from_dict(raw).control_every == 5
    raw["run"] = dict(raw["run"], control_rate_hz=300.0)
    with pytest.raises(ScenarioError, match="run.control_rate_hz"):
        scenario.from_dict(raw)


def test_controller_runs_every_nth_plant_step_and_logs_one_row_per_frame():
    sc = scenario.load("paper").with_control_rate(250)
    log = inprocess.run(sc, duration=0.2)
    assert log.control_every == 4 and log.dt == pytest.approx(0.004)
    assert log.meas.shape[0] == 50 and np.allclose(np.diff(log.t), 0.004)  # one row per control frame
    assert not np.array_equal(log.cmd[0], log.cmd[1])  # recomputed at every frame
    assert not np.array_equal(log.meas[1], log.meas[0])  # while the plant moved the frame's 4 steps
    fine = inprocess.run(sc.with_control_rate(1000), duration=0.2)
    assert fine.meas.shape[0] == 200 and np.array_equal(fine.meas[0], log.meas[0])  # the same start


def _acceptance(seed, duration, rate=None):
    sc = scenario.load("paper")
    if rate:
        sc = sc.with_control_rate(rate)
    return metrics.compute(inprocess.series_from_runlog(inprocess.run(sc, duration=duration, seed=seed)))


@pytest.fixture(scope="module", params=[1, 4, 42])
def short_run(request):
    return _acceptance(request.param, 60.0)


def test_position_figures_hold(short_run):
    m = short_run
    for axis in metrics.AXES:
        assert m[axis]["violation_time_s"] == 0.0, axis
    for axis in ("X", "Y", "Z"):
        assert m[axis]["convergence_time_s"] <= 1.5, axis
        assert m[axis]["max_abs_error"] <= 0.08, axis
        assert m[axis]["rms_error"] <= 0.025, axis
    assert m["max_thrust_N"] <= 3.0 * HOVER_WEIGHT


def test_roll_and_pitch_do_not_rock(short_run):
    m = short_run
    for axis in ("phi", "theta"):
        assert m[axis]["max_abs_error"] <= 2.5, axis
        assert m[axis]["rms_error"] <= 0.6, axis
        assert m[axis]["rate_rms_deg_s"] <= 8.0, axis
    for axis in ("phi", "theta", "psi"):
        assert m[axis]["torque_at_limit_after_startup_s"] == 0.0, axis
        assert m[axis]["min_margin"] >= 1.0, axis


def test_hodo_x_and_z(short_run):
    d1 = short_run["hodo_rms_error"]["d1"]
    assert d1[0] <= 0.05 and d1[2] <= 0.05


def test_hodo_y_sits_on_the_chosen_point_of_its_front(short_run):
    # Y cannot reach 0.05 (G_V = 0.1 through D_hat = eta + k_1 V; README, 'HODO d1 on Y'); the Y roots at 0.35x
    # bring it from ~0.12 (the shared gains) to ~0.08 on 180 s: well below the shared gains' noise, here on 60 s
    assert short_run["hodo_rms_error"]["d1"][1] <= 0.095


def test_a_filter_that_euler_cannot_step_at_the_controller_rate_is_refused():
    sc = scenario.load("paper").with_control_rate(1000).with_gains(gamma4=120.0, nu4=0.2)  # stable at 1 kHz
    with pytest.raises(ScenarioError, match="command filter 4"):
        sc.with_control_rate(200)
    slow = scenario.load("paper").with_control_rate(200)  # the shipped gains hold at 200 Hz
    with pytest.raises(ScenarioError, match="command filter 4"):
        inprocess.run(slow, duration=0.1, gains=sc.gains)  # gains handed to the loop are checked too
    # the scenario file itself: refused where the gains are built, so for the processes too
    raw = dict(sc.raw)
    raw["run"] = dict(raw["run"], control_rate_hz=200.0)
    raw["controller"] = dict(raw["controller"], gamma4=120.0, nu4=0.2)
    with pytest.raises(ScenarioError, match="control_rate_hz.*command filter 4"):
        scenario.from_dict(raw)
