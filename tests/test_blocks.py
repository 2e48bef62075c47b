"""Each controller block does what its equation says (the cores are pure functions)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.laws.gains import GainsError, from_mapping
from autopilot.paper import command_filter, dsc, fixed_time, fls, hodo
from autopilot.paper.spa import margin, safe_value

finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False)


@settings(max_examples=500, deadline=None)
@given(desired=finite, low=finite, width=st.floats(min_value=1e-3, max_value=1e6), h=st.floats(0.001, 0.499))
def test_spa_output_stays_inside_the_margin(desired, low, width, h):
    up = low + width
    out = safe_value(desired, low, up, h)
    eps = margin(low, up, h)
    tol = 1e-9 * max(1.0, abs(low), abs(up))
    assert low + eps - tol <= out <= up - eps + tol
    if low + eps <= desired <= up - eps:
        assert out == desired  # case III passes the desired value through untouched


def test_dsc_tracks_a_smooth_input_and_its_derivative():
    # r_zeta / zeta_c' = sigma2 / (s^2 + sigma1 s + sigma2): at omega = 0.3 the error is ~1.5 %
    s1, s2, dt = 20.0, 400.0, 1e-3
    zr, r = 0.0, 0.0
    errs, derrs = [], []
    for k in range(int(30 / dt)):
        t = k * dt
        zc, zc_dot = 2.0 * math.sin(0.3 * t), 0.6 * math.cos(0.3 * t)
        if t > 20:
            errs.append(abs(zr - zc))
            derrs.append(abs(r - zc_dot))
        zr, r = dsc.advance(zr, r, zc, s1, s2, dt)
    # steady-state: error ~ |zeta_c''| sigma1/sigma2-ish, well under 5 % of the amplitude
    assert max(errs) < 0.002  # 2 |s^2 / (s^2 + sigma1 s + sigma2)| at s = 0.3i
    assert max(derrs) < 0.02


@pytest.mark.parametrize("gamma,nu", [(80.0, 0.5), (12.0, 1.0), (40.0, 1.0), (120.0, 0.2)])
def test_command_filter_is_a_unity_gain_second_order_low_pass(gamma, nu):
    dt = 2e-5  # small against 1/gamma: explicit Euler's own damping error stays under 1 %
    # unity DC gain: a step settles on the input
    delta, eta = 0.0, 0.0
    for _ in range(int(20 / (nu * gamma) / dt) + 20000):
        delta, eta = command_filter.advance(delta, eta, 1.0, gamma, nu, dt)
    assert delta == pytest.approx(1.0, abs=1e-6)
    # second-order roll-off: at 10 omega_n the gain is ~ 1/100 (-40 dB/decade), at omega_n it is 1/(2 nu)
    for w, expected in ((gamma, 1.0 / (2 * nu)), (10 * gamma, 1.0 / math.hypot(99.0, 20 * nu))):
        delta, eta, peak = 0.0, 0.0, 0.0
        n = int((12.0 / (nu * gamma) + 10 * 2 * math.pi / w) / dt)  # let the transient die out first
        for k in range(n):
            delta, eta = command_filter.advance(delta, eta, math.sin(w * k * dt), gamma, nu, dt)
            if k > n - 5 * 2 * math.pi / w / dt:
                peak = max(peak, abs(delta))
        assert peak == pytest.approx(expected, rel=0.03)


def _observe(order, gains, t_end=10.0, dt=1e-3, amp=1.0, w=0.5):
    """HODO on a double integrator x'' = u + D(t) (observer state x = velocity)."""
    eta = np.zeros(hodo.MAX_ORDER)
    k = np.zeros(hodo.MAX_ORDER)
    k[:order] = gains
    v = 0.3
    hodo.initialise(eta, 0, order, k, v)
    worst_d, worst_dd = 0.0, 0.0
    for step in range(int(t_end / dt)):
        t = step * dt
        u = -0.5 * v + math.cos(1.3 * t)  # any known input
        d, d_dot = amp * math.sin(w * t), amp * w * math.cos(w * t)
        if t >= t_end - 4.0:
            worst_d = max(worst_d, abs(hodo.estimate(eta, 0, 0, k, v) - d))
            worst_dd = max(worst_dd, abs(hodo.estimate(eta, 0, 1, k, v) - d_dot))
        hodo.advance(eta, 0, order, k, v, u, 0.0, dt)
        v += (u + d) * dt
    return worst_d, worst_dd


def test_hodo_converges_on_a_sinusoidal_disturbance():
    # (s + 10)^2: after 6 s, |D_hat - D| < 0.01 and |D_hat' - D'| < 0.05 for D = sin(0.5 t)
    err, derr = _observe(2, [20.0, 100.0])
    assert err < 0.01
    assert derr < 0.05


def test_higher_order_hodo_tracks_a_sinusoid_better():
    # r = 3 with (s + 10)^3 estimates D'' too, so its error on a sinusoid is an order smaller
    err2, _ = _observe(2, [20.0, 100.0])
    err3, _ = _observe(3, [30.0, 300.0, 1000.0])
    assert err3 < err2 / 5


def test_hodo_gains_must_be_hurwitz():
    assert hodo.is_hurwitz([2.0, 2.0])
    assert not hodo.is_hurwitz([1.0, 1.0, 5.0])  # all positive but s^3+s^2+s+5 is unstable (E10 amended)
    with pytest.raises(GainsError, match="Hurwitz"):
        from_mapping(hodo_order=3, hodo_k1=[1.0, 1.0, 5.0], hodo_k2=[3.0, 3.0, 1.0])


def _settle_time(e0, a, b, h1, h2, tol=1e-4, t_max=50.0, dt=1e-4):
    e, t = e0, 0.0
    while abs(e) > tol and t < t_max:
        e += dt * (-h1 * fixed_time.sig(e, a) - h2 * fixed_time.sig(e, b))
        t += dt
    return t, e


@pytest.mark.parametrize("e0", [1e-2, 1e-1, 1.0, 10.0, 100.0, 1e3, -1e3])
def test_fixed_time_law_settles_before_lemma_3_bound(e0):
    h1, h2, j, l = 0.3, 2.5, 0.8, 1.1
    a, b = 4 * j - 3, 4 * l - 3  # E1: 0.2 and 1.4
    t_max = 1.0 / (h1 * (1 - a)) + 1.0 / (h2 * (b - 1))  # Lemma 3 with V = |e|, rho = 1
    t, _ = _settle_time(e0, a, b, h1, h2, t_max=t_max)
    assert t < t_max


def test_printed_exponents_are_not_fixed_time():
    # (44) as printed gives exponents 4j-1 = 2.2 and 4l-1 = 3.4: from e0 = 1 it is nowhere near
    # zero at the corrected law's bound (E1)
    h1, h2 = 0.3, 2.5
    t_max = 1.0 / (h1 * 0.8) + 1.0 / (h2 * 0.4)
    t, e = _settle_time(1.0, 2.2, 3.4, h1, h2, t_max=t_max, dt=1e-3)
    assert t >= t_max and abs(e) > 0.1


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-50, 50), min_size=6, max_size=6), st.sampled_from([(10.0, 1), (1.0, 10)]))
def test_fls_basis_functions_sum_to_one(x, width_scale):
    width, scale = width_scale
    centres = np.array([(12.0 - 2.0 * i) / scale for i in range(1, 12)])
    out = np.empty(fls.N_RULES)
    fls.basis_into(np.array(x), 0, centres, width, out)
    assert out.sum() == pytest.approx(1.0, abs=1e-12)
    assert np.all(out >= 0)
