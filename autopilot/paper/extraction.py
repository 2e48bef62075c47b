"""Thrust and attitude extraction, eq. (60), with E14 and M5.

From Sigma_1 = R(Omega) F_V, F_V = [0, 0, -T_mr], R = Rz Ry Rx (body -> NED):

    theta_d = atan2(-(S11 c_psi + S12 s_psi), -S13)
    phi_d   = atan(cos(theta_d) (S11 s_psi - S12 c_psi) / S13)
    T_mr    = -S13 / (cos(phi) cos(theta))        with the MEASURED phi, theta (E14)

(60) needs S13 < 0, which the paper does not state: S13 <- min(S13, -kappa m g) (E14,
kappa = 0.1). The thrust uses the measured angles so that the vertical force delivered is S13
exactly even while the attitude lags (the printed T = -S13/(c phi_d c theta_d) diverged a
reference run in 0.17 s). psi is the measured yaw (M5): with psi_d the delivered horizontal
force would be rotated by psi - psi_d.
"""

import math

from helisitl.core.jit import njit


@njit
def attitude_and_thrust(s11, s12, s13, psi, phi_meas, theta_meas, floor):
    """(phi_d, theta_d, T_mr) from the desired force; ``floor`` = kappa m g > 0."""
    s13 = min(s13, -floor)
    cp, sp = math.cos(psi), math.sin(psi)
    theta_d = math.atan2(-(s11 * cp + s12 * sp), -s13)
    phi_d = math.atan(math.cos(theta_d) * (s11 * sp - s12 * cp) / s13)
    thrust = -s13 / (math.cos(phi_meas) * math.cos(theta_meas))
    return phi_d, theta_d, thrust
