"""HODO d1 error: the per-axis bandwidth of HODO-1 and the noise floor it trades against.

The lumped D the metric compares with is the paper's D_1 of (37): the drift d1 + Delta f - phi_hat, not the
diffusion G_V dW. D_hat = eta + k_1 V passes that diffusion through (relative degree 1), so on Y (G_V = 0.1)
the estimate's noise, not its lag, sets the error; a slower Y observer trades the one for the other.
"""

import math

import numpy as np
import pytest

from autopilot.laws.gains import GainsError, from_mapping
from autopilot.paper import hodo

SIGMA_Y = 0.1  # G_V on Y at psi = 0 (Section 5)


def _chain(order, gains, scale, n=2000, dt=0.004, seed=3):
    """D_hat of one HODO axis on V' = u + D(t) + sigma w, with the given gains and bandwidth factor."""
    rng = np.random.default_rng(seed)
    eta = np.zeros(hodo.MAX_ORDER)
    k = np.zeros(hodo.MAX_ORDER)
    k[:order] = gains
    v = 0.2
    hodo.initialise(eta, 0, order, k, v, scale)
    out = np.empty(n)
    for step in range(n):
        t = step * dt
        u = math.cos(0.7 * t)
        out[step] = hodo.estimate(eta, 0, 0, k, v, scale)
        hodo.advance(eta, 0, order, k, v, u, 0.0, dt, scale)
        v += (u + 0.5 * math.sin(0.1 * t)) * dt + SIGMA_Y * math.sqrt(dt) * rng.standard_normal()
    return out


def test_axis_factor_one_is_the_shared_observer_bit_for_bit():
    eta_a, eta_b = np.zeros(hodo.MAX_ORDER), np.zeros(hodo.MAX_ORDER)
    k = np.array([2.0, 2.0, 0.0, 0.0])
    hodo.initialise(eta_a, 0, 2, k, 0.3)
    hodo.initialise(eta_b, 0, 2, k, 0.3, 1.0)
    for step in range(200):
        x = 0.3 + 0.01 * step
        hodo.advance(eta_a, 0, 2, k, x, 0.1, 0.02, 0.004)
        hodo.advance(eta_b, 0, 2, k, x, 0.1, 0.02, 0.004, 1.0)
    assert np.array_equal(eta_a, eta_b)
    assert hodo.estimate(eta_a, 0, 0, k, 1.0) == hodo.estimate(eta_b, 0, 0, k, 1.0, 1.0)


@pytest.mark.parametrize("order,gains", [(2, [2.0, 2.0]), (3, [6.0, 11.0, 6.0])])
def test_axis_factor_scales_every_root_and_equals_the_scaled_gains(order, gains):
    c = 0.3
    scaled = [gains[s] * c ** (s + 1) for s in range(order)]
    roots = np.sort_complex(np.roots([1.0, *gains]) * c)
    assert np.allclose(np.sort_complex(np.roots([1.0, *scaled])), roots)
    assert hodo.is_hurwitz(scaled)
    assert np.allclose(_chain(order, gains, c), _chain(order, scaled, 1.0), rtol=0, atol=1e-12)


def test_slower_y_observer_carries_less_diffusion():
    # with the shared gains (roots at 1.41 rad/s) the Y estimate carries ~0.12 m/s^2 of G_V dW;
    # scaled to ~0.35 rad/s it is about half that (the frequency-domain floor of this form is ~0.064)
    truth = 0.5 * np.sin(0.1 * np.arange(45000) * 0.004)
    after = slice(2500, None)  # after 10 s
    fast = _chain(2, [2.0, 2.0], 1.0, n=45000)
    slow = _chain(2, [2.0, 2.0], 0.25, n=45000)
    rms_fast = float(np.sqrt(np.mean((fast - truth)[after] ** 2)))
    rms_slow = float(np.sqrt(np.mean((slow - truth)[after] ** 2)))
    assert rms_fast > 0.1
    assert rms_slow < 0.075


@pytest.mark.parametrize("value", [[1.0, 1.0], [1.0, 0.0, 1.0], [1.0, -0.5, 1.0]])
def test_bad_axis_factors_are_refused_by_name(value):
    with pytest.raises(GainsError, match="hodo_bw1"):
        from_mapping(hodo_bw1=value)


def test_axis_factors_default_to_the_shared_gains():
    g = from_mapping()
    assert list(g.hodo_bw1) == [1.0, 1.0, 1.0] and list(g.hodo_bw2) == [1.0, 1.0, 1.0]
