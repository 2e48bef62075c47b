"""Compensation signals, eq. (34), removing the command-filter error from the tracking errors.

    d rho1/dt = rho2 + delta2 - alpha1 - k_rho1 rho1
    d rho2/dt = -k_rho2 rho2
    d rho3/dt = H (rho4 + delta4 - mu_c) - k_rho3 rho3        (E11: H delta4 - alpha2 = H(delta4 - mu_c))
    d rho4/dt = -k_rho4 rho4

M2: rho2 and rho4 start at 0 and stay 0, so e2 = z2 and e4 = z4; they are kept for fidelity.
The compensated errors are e_i = z_i - rho_i, (30)-(33).
"""

from helisitl.core.jit import njit


@njit
def rho_position_rate(rho1, rho2, delta2, alpha1, k_rho1):
    """d rho1/dt for one axis."""
    return rho2 + delta2 - alpha1 - k_rho1 * rho1


@njit
def rho_decay_rate(rho, k_rho):
    """d rho2/dt and d rho4/dt."""
    return -k_rho * rho


@njit
def rho_attitude_rate(rho3, h_row_dot, k_rho3):
    """d rho3/dt for one axis, given the row product H_i . (rho4 + delta4 - mu_c)."""
    return h_row_dot - k_rho3 * rho3
