"""Second-order dynamic surface control (tracking differentiator), eq. (14) as corrected by E5.

    d zeta_r/dt = r_zeta - sigma1 (zeta_r - zeta_c),     d r_zeta/dt = -sigma2 (zeta_r - zeta_c)

char. poly s^2 + sigma1 s + sigma2: Hurwitz for sigma1, sigma2 > 0. zeta_r is the smooth safe
reference, r_zeta the estimate of d zeta_c/dt. Gains: position (1, 0.1) as printed; attitude
faster than E20's (20, 100), whose zero at -5 overshot the clipped pitch command (E26; the values
flown are the scenario's, autopilot/laws/gains.py has the defaults).
Initial state (E24): zeta_r = zeta_c(0), r = 0.
"""

from helisitl.core.jit import njit


@njit
def derivatives(zeta_r, r_zeta, zeta_c, sigma1, sigma2):
    """(d zeta_r/dt, d r_zeta/dt) of the E5 differentiator."""
    err = zeta_r - zeta_c
    return r_zeta - sigma1 * err, -sigma2 * err


@njit
def advance(zeta_r, r_zeta, zeta_c, sigma1, sigma2, dt):
    """One explicit Euler step of the differentiator."""
    dz, dr = derivatives(zeta_r, r_zeta, zeta_c, sigma1, sigma2)
    return zeta_r + dz * dt, r_zeta + dr * dt
