"""The plant model: hover, free fall, kinematics, diffusion, determinism."""

import math

import numpy as np
import pytest

from helisitl.core.kinematics import euler_rates, rotation
from helisitl.run import inprocess, scenario
from simulator.dynamics import step
from simulator.params import make_plant_params

ZERO_SIGNALS = np.zeros((3, 11))


def calm_plant(**kw):
    args = dict(mass=800.0, inertia=[358.4, 777.9, 601.4], g=9.8, d1=ZERO_SIGNALS, d2=ZERO_SIGNALS,
                gv=[0, 0, 0, 0, 0], gmu=[0, 0, 0], thrust_max=4e4, torque_max=2e4)  # fmt: skip
    args.update(kw)
    return make_plant_params(**args)


def fly(p, x, cmd, seconds, dt=1e-3, draws=None):
    for k in range(int(round(seconds / dt))):
        x = step(x, np.asarray(cmd, float), k * dt, dt, np.zeros(6) if draws is None else draws[k], p)
    return x


def test_true_plant_is_ten_percent_heavier():
    p = calm_plant()
    assert p.mass == pytest.approx(880.0) and p.jy == pytest.approx(1.1 * 777.9)  # E22


def test_hover_holds_with_true_weight_and_no_disturbance():
    p = calm_plant()
    x0 = np.zeros(12)
    x0[2] = -10.0
    x = fly(p, x0, [p.mass * p.g, 0, 0, 0], 10.0)
    assert np.max(np.abs(x - x0)) < 1e-9


def test_free_fall_at_g_without_thrust():
    p = calm_plant()
    x = fly(p, np.zeros(12), [0, 0, 0, 0], 2.0)
    assert x[5] == pytest.approx(9.8 * 2.0, rel=1e-9)  # NED: down is +Z
    assert x[2] == pytest.approx(0.5 * 9.8 * 4.0, rel=2e-3)  # Euler: O(dt) from the exact value
    assert np.allclose(x[[0, 1, 3, 4, 6, 7, 8, 9, 10, 11]], 0.0)


def test_thrust_is_limited_to_its_range():
    p = calm_plant(thrust_max=1000.0)
    x = fly(p, np.zeros(12), [-5e4, 0, 0, 0], 1.0)  # negative thrust is clipped to 0: free fall
    assert x[5] == pytest.approx(9.8, rel=1e-9)
    x = fly(p, np.zeros(12), [1e9, 0, 0, 0], 1.0)  # clipped to 1000 N
    assert x[5] == pytest.approx(9.8 - 1000.0 / p.mass, rel=1e-9)


def test_rotation_is_orthonormal_and_euler_kinematics_match_body_rates():
    rng = np.random.default_rng(3)
    for _ in range(200):
        phi, theta, psi = rng.uniform(-1.2, 1.2, 3)
        r = np.array(rotation(phi, theta, psi)).reshape(3, 3)
        assert np.allclose(r @ r.T, np.eye(3), atol=1e-12) and np.linalg.det(r) == pytest.approx(1.0)
        # dR/dt = R [mu]x must equal the R of the Euler angles moved by H mu (M1)
        mu = rng.uniform(-1, 1, 3)
        h = 1e-6
        rates = euler_rates(phi, theta, *mu)
        r2 = np.array(rotation(phi + h * rates[0], theta + h * rates[1], psi + h * rates[2])).reshape(3, 3)
        skew = np.array([[0, -mu[2], mu[1]], [mu[2], 0, -mu[0]], [-mu[1], mu[0], 0]])
        assert np.allclose((r2 - r) / h, r @ skew, atol=1e-5)


def test_noise_increments_have_variance_g_squared_dt():
    gv = [0.03, 0.1, 0.3, 0.006, 0.6]
    gmu = [0.01, 0.02, 0.1]
    p = calm_plant(gv=gv, gmu=gmu)
    x = np.zeros(12)
    x[1], x[2], x[8], x[3], x[5] = 2.0, -3.0, 0.5, 1.5, 2.0  # Y, Z, psi, u, w
    dt = 1e-3
    cmd = np.array([p.mass * p.g, 0, 0, 0])
    n = 40000
    draws = np.random.default_rng(0).standard_normal((n, 6))
    base = step(x, cmd, 0.0, dt, np.zeros(6), p)
    inc = np.array([step(x, cmd, 0.0, dt, d, p) - base for d in draws])
    g_v = [gv[0] * 2.0 * 0.5, gv[1] * math.cos(gv[2] * 0.5), gv[3] * math.sin(gv[4] * -3.0)]
    g_mu = [gmu[0] * 1.5 * 2.0, 0.0, gmu[1] * math.sin(gmu[2] * 2.0)]
    for col, g in zip((3, 4, 5, 9, 10, 11), g_v + g_mu, strict=True):
        assert np.var(inc[:, col]) == pytest.approx(g * g * dt, rel=0.03, abs=1e-18)


def test_one_seed_gives_one_trajectory_bit_for_bit():
    sc = scenario.load("paper")
    a = inprocess.run(sc, duration=2.0, seed=5)
    b = inprocess.run(sc, duration=2.0, seed=5)
    c = inprocess.run(sc, duration=2.0, seed=6)
    assert np.array_equal(a.meas, b.meas) and np.array_equal(a.out, b.out)
    assert not np.array_equal(a.meas, c.meas)
