"""Fixed-time backstepping laws (44), (57), (66), (79), corrected by E1, E2, E9, E12, E13, E15.

Per axis, with sig^a(e) = sign(e)|e|^a:

    tau(e) = -h_1 sig^(4j-3)(e) - h_2 sig^(4l-3)(e)                              (E1, E1 amended)

j = 0.8 gives the exponent 0.2 < 1 and l = 1.1 gives 1.4 > 1, so e' = tau(e) - c e settles in
fixed time (the printed A^(2j-1) e, i.e. exponents 2.2 and 3.4, do not: E1); j must lie in
(3/4, 1) or the term is singular at e = 0.

    alpha1  = tau_1(e1) + delta1' - 3/4 e1 - k_rho1 rho1                            (44), E9
    Sigma_1 = m (tau_2(e2) + delta2' - k_rho2 rho2 - 1/4 e2 - G - phi_hat1 - D_hat1
                 - 1/2 e2^3 - 1/2 Lambda1^-2 e2^3 - c_ito e2 |G_V|^4)              (57), E15, E9
    alpha2  = tau_3(e3) + delta3' - k_rho3 rho3 - 3/4 3^(1/3) (sum_j |H_ij|^(4/3)) e3   (66), E12
    Sigma_2 = J (tau_4(e4) + delta4' - k_rho4 rho4 + J^-1(mu x J mu) - 1/4 e4 - phi_hat2 - D_hat2
                 - 1/2 e4^3 - 1/2 Lambda2^-2 e4^3 - c_ito e4 |G_mu|^4)             (79), E15, E3

Departure R1 (README, "The paper, as implemented"): the sub-linear term sig^(4j-3)(e) has an unbounded
slope at e = 0 (0.2 h |e|^-0.8: 17 1/s at 1 cm for h11 = 0.4), so at small errors the position loop
ends up faster than the velocity loop and the velocity noise is amplified without bound. Inside a
boundary layer |e| < eps it is replaced by its chord, eps^(4j-4) e (continuous at eps, the paper's law
outside; eps = 0 is the printed law): fixed-time convergence into the layer, a linear loop inside it.

alpha2 is an Euler-rate command (E11); the -1/2 Lambda^-2 e^3 terms are the optional extra
damping of E9 amended. c_ito: 3/4 under the per-axis quartic W = 1/4 sum e^4 (E13 amended);
the term is negligible here (|G|^4 ~ 1e-4) either way.
"""

import math

from helisitl.core.jit import njit

YOUNG_H = 0.75 * 3.0 ** (1.0 / 3.0)  # E12: per-entry Young bound of e3^3 H e4, c^4 = 3


@njit
def sig(e, a):
    """sign(e) |e|^a."""
    return math.copysign(abs(e) ** a, e)


@njit
def sig_layer(e, a, eps):
    """sig^a(e) outside |e| < eps, its chord eps^(a-1) e inside (R1); eps = 0: sig^a(e)."""
    if abs(e) < eps:
        return eps ** (a - 1.0) * e
    return sig(e, a)


@njit
def fixed_time_term(e, h1, h2, j_exp, l_exp, eps):
    """-h1 sig^(4j-3)(e) - h2 sig^(4l-3)(e) (E1), the first with the boundary layer eps (R1)."""
    return -h1 * sig_layer(e, 4.0 * j_exp - 3.0, eps) - h2 * sig(e, 4.0 * l_exp - 3.0)


@njit
def virtual_velocity(e1, rho1, delta1_rate, h11, h12, j_exp, l_exp, k_rho1, eps):
    """alpha1 for one axis, (44) as corrected by E1, E9."""
    return fixed_time_term(e1, h11, h12, j_exp, l_exp, eps) + delta1_rate - 0.75 * e1 - k_rho1 * rho1


@njit
def force(mass, e2, rho2, delta2_rate, gravity, phi_hat, d_hat, h21, h22, j_exp, l_exp, k_rho2, lam, ito, eps):
    """Sigma_1 for one axis (N), (57) as corrected by E1, E9, E13, E15. ``ito`` = c_ito |G_V|^4."""
    e3 = e2 * e2 * e2
    acc = (
        fixed_time_term(e2, h21, h22, j_exp, l_exp, eps) + delta2_rate - k_rho2 * rho2 - 0.25 * e2 - gravity
        - phi_hat - d_hat - 0.5 * e3 - 0.5 * e3 / (lam * lam) - ito * e2
    )  # fmt: skip
    return mass * acc


@njit
def h_gain(h_row_abs_sum):
    """The E12 damping gain 3/4 3^(1/3) sum_j |H_ij|^(4/3) for one row of H."""
    return YOUNG_H * h_row_abs_sum


@njit
def _abs_pow(v, k):
    """|v|^k for k > 0; H has exact 0 and 1 entries, whose powers are exact without a pow call."""
    a = abs(v)
    return a if a == 0.0 or a == 1.0 else a**k


@njit
def row_power_sum(a, b, c):
    """sum_j |H_ij|^(4/3) for one row (a, b, c) of H."""
    k = 4.0 / 3.0
    return _abs_pow(a, k) + _abs_pow(b, k) + _abs_pow(c, k)


@njit
def virtual_euler_rate(e3, rho3, delta3_rate, h_row_abs_sum, h31, h32, j_exp, l_exp, k_rho3, eps):
    """alpha2 for one axis (an Euler-rate command, E11), (66) as corrected by E1, E12."""
    return (
        fixed_time_term(e3, h31, h32, j_exp, l_exp, eps) + delta3_rate - k_rho3 * rho3
        - h_gain(h_row_abs_sum) * e3
    )  # fmt: skip


@njit
def torque(inertia, e4, rho4, delta4_rate, gyro, phi_hat, d_hat, h41, h42, j_exp, l_exp, k_rho4, lam, ito, eps):
    """Sigma_2 for one axis (N m), (79) as corrected by E1, E3, E9, E13, E15."""
    e3 = e4 * e4 * e4
    acc = (
        fixed_time_term(e4, h41, h42, j_exp, l_exp, eps) + delta4_rate - k_rho4 * rho4 + gyro - 0.25 * e4
        - phi_hat - d_hat - 0.5 * e3 - 0.5 * e3 / (lam * lam) - ito * e4
    )  # fmt: skip
    return inertia * acc
