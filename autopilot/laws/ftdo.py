"""Fixed-time disturbance observer (FTDO), the observer of the scheme of [43].

[43] Ma, Ren, Tao, Fu, Wang, "FTDO-based adaptive fuzzy fixed-time tracking control for uncertain
unmanned helicopter with output constraints", Aerosp. Sci. Technol. 2023, 147, 109019. The paper
is not available here: this is the standard form of a fixed-time disturbance observer, an
extended-state observer whose correction terms are bi-limit homogeneous (a power alpha < 1 that
dominates near zero, a power beta > 1 that dominates far from it; Andrieu, Praly, Astolfi, SIAM J.
Control Optim. 2008, 47, 1814-1850; the fixed-time differentiator of Cruz-Zavala, Moreno,
Fridman, IEEE Trans. Autom. Control 2011, 56, 2727-2733, eq. (3)), built from that definition.
Per loop and axis, with x = V (loop 1) or mu (loop 2), f the known drift plus the applied input
(E16d) and phi_hat the FLS output (E16b), eps = z1 - x:

    dz1/dt = f + phi_hat + z2 - l1/2 (sig^a(eps) + sig^b(eps))
    dz2/dt =                  - l2/2 (sig^(2a-1)(eps) + sig^(2b-1)(eps))        D_hat = z2

with 1/2 < a < 1 < b. For a = b = 1 it is the linear observer s^2 + l1 s + l2; the power terms
make it converge in a time bounded independently of the initial error for a constant D. It
estimates D, not its derivatives: a drifting D leaves a lag, which the HODO removes
(Sec. 5 of Ren et al.: "FTDO has no way to determine an unbiased estimate of the disturbance").

Gain budget: in the linear limit (a = b = 1, |eps| = 1) the observer is the Butterworth pair
l1 = sqrt(2) w, l2 = w^2 with w the -3 dB bandwidth of the HODO (:func:`autopilot.ndo.hodo_bandwidth`):
w = 2.91 rad/s (loop 1, k = (2, 2)) and 3.41 rad/s (loop 2, k = (1.5, 4)); D_hat/D = l2/(s^2 +
l1 s + l2) then has the HODO's bandwidth. Near eps = 0 the sig^a terms are stiffer (that is
what makes it fixed-time). Exponents a = 0.8 (the paper's j) and b = 1.2.
Initial state: z1(0) = x(0), z2(0) = 0 (D_hat(0) = 0, as M3 for the HODO).
"""

import math

from helisitl.core.jit import njit

FIELDS = {
    "ftdo_l11": 4.1165, "ftdo_l12": 8.4727,  # loop 1: sqrt(2) w, w^2, w = 2.9108 rad/s
    "ftdo_l21": 4.8223, "ftdo_l22": 11.6273,  # loop 2: w = 3.4099 rad/s
    "ftdo_a": 0.8, "ftdo_b": 1.2,
}  # fmt: skip


@njit
def _sig(e, a):
    return math.copysign(abs(e) ** a, e)


@njit
def initialise(state, i, x):
    """z1 = x, z2 = 0."""
    state[i] = x
    state[i + 1] = 0.0


@njit
def estimate(state, i):
    """D_hat = z2."""
    return state[i + 1]


@njit
def advance(state, i, l1, l2, a, b, x, drift, phi_hat, dt):
    """One explicit Euler step of (z1, z2)."""
    eps = state[i] - x
    dz1 = drift + phi_hat + state[i + 1] - 0.5 * l1 * (_sig(eps, a) + _sig(eps, b))
    dz2 = -0.5 * l2 * (_sig(eps, 2.0 * a - 1.0) + _sig(eps, 2.0 * b - 1.0))
    state[i] += dz1 * dt
    state[i + 1] += dz2 * dt
