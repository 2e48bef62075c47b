"""High-order disturbance observer, eq. (47), (69), with E10, E16 (and E10 amended for r >= 3).

Per loop (x = V for loop 1, x = mu for loop 2; X1 = V, X2 = mu, E16c), per axis, order r >= 2:

    D_hat^(s) = eta_s + k_s x                                        s = 0 .. r-1
    d eta_s/dt = -k_s (f + D_hat + phi_hat) + D_hat^(s+1)            s < r-1
    d eta_{r-1}/dt = -k_{r-1} (f + D_hat + phi_hat)

f is the known drift plus the input actually applied (E16d): loop 1 f = R(Omega) F_V/m + G
with F_V = [0, 0, -T_mr] as delivered, loop 2 f = -J^-1(mu x J mu) + J^-1 Sigma_2; phi_hat is
the FLS output and uses the estimated weights (E16b). The error obeys
d/dt D_tilde = K D_tilde + [0 .. D^(r)] with K the companion matrix of
s^r + k_0 s^(r-1) + ... + k_(r-1): it must be Hurwitz (E10, E10 amended); ``is_hurwitz``
checks it. It estimates D = x' - f - phi_hat = d + the part of Delta f the FLS has not learnt.
Initial state (M3): D_hat(0) = 0, i.e. eta_s(0) = -k_s x(0).

Departure R2 (README): D_hat = eta_0 + k_0 x passes the diffusion of x (G_V dW) straight through
(relative degree 1: with G_Vy = 0.1 the Y estimate carries 0.12 m/s^2 RMS of white noise, which Sigma_1
turns into tilt commands). An optional output filter, with the observer's own derivative estimate as
feed-forward so that it adds no lag to what the observer tracks,

    d D_f/dt = w_f (D_hat - D_f) + D_hat'

makes the noise path relative degree 2; D_f replaces D_hat in the control law (w_f = 0: the printed
observer). It starts at D_f(0) = 0 = D_hat(0).

Per-axis bandwidth: (47) allows any design matrices k_1s > 0; here they are diagonal,
axis i using k_s c_i^(s+1) (``scale`` = c_i): every root of the polynomial above is multiplied by
c_i, so the damping is kept, the bandwidth scales by c_i and Hurwitz stays Hurwitz. c_i = 1 is the
shared gain bit for bit (1.0 ** n = 1.0).
"""

import numpy as np

from helisitl.core.jit import njit

MAX_ORDER = 4


def is_hurwitz(gains) -> bool:
    """True when s^r + k_0 s^(r-1) + ... + k_(r-1) has all roots in the open left half plane."""
    if len(gains) < 2 or any(not np.isfinite(k) or k <= 0 for k in gains):
        return False
    roots = np.roots(np.concatenate(([1.0], np.asarray(gains, float))))
    return bool(np.all(roots.real < 0))


@njit
def gain(gains, s, scale):
    """k_s c^(s+1): stage s of the observer whose roots are those of ``gains`` times c = ``scale``."""
    return gains[s] * scale ** (s + 1)


@njit
def initialise(eta, first, order, gains, x, scale=1.0):
    """eta_s = -k_s x, so every estimate starts at zero (M3)."""
    for s in range(order):
        eta[first + s] = -gain(gains, s, scale) * x


@njit
def estimate(eta, first, s, gains, x, scale=1.0):
    """D_hat^(s) = eta_s + k_s x."""
    return eta[first + s] + gain(gains, s, scale) * x


@njit
def advance(eta, first, order, gains, x, drift, phi_hat, dt, scale=1.0):
    """One explicit Euler step of the observer chain for one axis."""
    innovation = drift + eta[first] + gain(gains, 0, scale) * x + phi_hat
    for s in range(order):
        d_eta = -gain(gains, s, scale) * innovation
        if s + 1 < order:
            d_eta += eta[first + s + 1] + gain(gains, s + 1, scale) * x
        eta[first + s] += d_eta * dt


@njit
def advance_output_filter(d_f, d_hat, d_hat_rate, w_f, dt):
    """One Euler step of the R2 output filter; returns the new D_f."""
    return d_f + (w_f * (d_hat - d_f) + d_hat_rate) * dt
