"""Command filters (26)-(29), with E6, E7, E18.

    d delta/dt = Gamma eta,    d eta/dt = -2 nu Gamma eta - Gamma (delta - input)

a unity-gain second-order low-pass with natural frequency Gamma and damping nu; delta is the
filtered command and Gamma eta its derivative. Inputs (E6): (26) P_r, (27) alpha1, (28) the
attitude safe reference Omega_r, (29) the body-rate command H^-1 alpha2 (E11). Initial state
(E7): delta(0) = input(0), eta(0) = 0. Gains: E18 shows the printed Gamma = (5, 0.3, 1, 0.1)
unstable (Routh: Gamma > k_rho/(2 nu)); the gains flown are the scenario's ``[controller]`` ones
(autopilot/laws/gains.py has the defaults), chosen inside that bound (E26).

Departure R3 (README): an optional limit |Gamma eta| <= rate_max on the filtered derivative (a
rate-limited command filter as in Farrell et al.'s command-filtered backstepping, whose
compensation signals (34) absorb the difference). On (29) it bounds the angular acceleration that
the torque law (79) feeds forward, so the start-up swing stays within the torque limit.
rate_max = 0 is the printed filter.
"""

from helisitl.core.jit import njit


@njit
def rate(eta, gamma):
    """d delta/dt = Gamma eta: the filtered derivative the backstepping laws use."""
    return gamma * eta


@njit
def advance(delta, eta, command, gamma, nu, dt):
    """One explicit Euler step of the filter."""
    d_delta = gamma * eta
    d_eta = -2.0 * nu * gamma * eta - gamma * (delta - command)
    return delta + d_delta * dt, eta + d_eta * dt


@njit
def advance_limited(delta, eta, command, gamma, nu, rate_max, dt):
    """:func:`advance` with the filtered derivative Gamma eta kept within +-rate_max (R3; 0 = no limit)."""
    delta, eta = advance(delta, eta, command, gamma, nu, dt)
    if rate_max > 0.0:
        limit = rate_max / gamma
        eta = min(max(eta, -limit), limit)
    return delta, eta
