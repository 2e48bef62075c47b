"""First-order nonlinear disturbance observer (NDO), the observer of the scheme of [25].

[25] He, Yan, Sun, Chen, "Adaptive neural network control of a flapping wing micro aerial vehicle
with disturbance observer", IEEE Trans. Cybern. 2017, 47, 3452-3465. The paper is not available
here: this is the standard form of a first-order nonlinear disturbance observer (Chen, Ballance,
Gawthrop, O'Reilly, IEEE Trans. Ind. Electron. 2000, 47, 932-938, eq. (8)-(10)), built from its
definition and written in the notation of the HODO (47) so that it drops into the same place
("a first-order NDO in place of the HODO", Table 3 of Ren et al. 2024). Per loop and axis, with
x = V (loop 1) or mu (loop 2), f the known drift plus the applied input (E16d) and phi_hat the
FLS output (E16b):

    D_hat = z + L x,        dz/dt = -L (f + phi_hat + D_hat)

so that dD_hat/dt = L (x' - f - phi_hat - D_hat) = L D_tilde and

    d D_tilde / dt = -L D_tilde + D'

a first-order low-pass of the lumped disturbance D = x' - f - phi_hat: unbiased for a constant D,
lagging by D'/L for a ramp (the HODO with r = 2 removes that lag; Sec. 5: "unbiased estimate of
the time derivatives"). It is the HODO of order r = 1.

Gain budget: L is the -3 dB bandwidth of the HODO's D -> D_hat transfer (k1 s + k2)/(s^2 + k1 s
+ k2) with the HODO gains of Section 5 (``matched_gain``): L1 = 2.91 rad/s for k = (2, 2), L2 =
3.41 rad/s for k = (1.5, 4). Initial state (M3): D_hat(0) = 0, i.e. z(0) = -L x(0).
"""

import numpy as np

from helisitl.core.jit import njit

FIELDS = {"ndo_l1": 2.9107, "ndo_l2": 3.4099}  # matched_gain((2, 2)), matched_gain((1.5, 4))


def hodo_bandwidth(gains) -> float:
    """-3 dB frequency (rad/s) of D_hat/D = (k_0 s^(r-1) + ... + k_(r-1)) / (s^r + k_0 s^(r-1) + ...)."""
    k = np.asarray(gains, float)
    den = np.concatenate(([1.0], k))
    w = np.logspace(-3, 3, 200001)
    s = 1j * w
    mag = np.abs(np.polyval(k, s) / np.polyval(den, s))
    return float(w[np.argmax(mag < 1.0 / np.sqrt(2.0))])


def matched_gain(hodo_gains) -> float:
    """The NDO gain L whose bandwidth L / (s + L) equals the HODO's: L = its -3 dB frequency."""
    return hodo_bandwidth(hodo_gains)


@njit
def initialise(state, i, gain, x):
    """z = -L x, so that D_hat(0) = 0."""
    state[i] = -gain * x


@njit
def estimate(state, i, gain, x):
    """D_hat = z + L x."""
    return state[i] + gain * x


@njit
def advance(state, i, gain, x, drift, phi_hat, dt):
    """One explicit Euler step of dz/dt = -L (f + phi_hat + D_hat)."""
    state[i] += -gain * (drift + phi_hat + state[i] + gain * x) * dt
