"""Fuzzy logic system, eq. (7)-(9), (35)-(36), adaptive laws (56), (78); E4, E19.

Each loop has its own FLS (E19): Xi_1(P, V) and Xi_2(Omega, mu), 11 rules over 6 inputs.
Rule i's firing strength is the product over the inputs of Gaussian memberships
exp(-(h_j - c_i)^2 / s^2) (E19: the square is missing in (94)-(95)), normalised over the
rules as in (8) (E19: with a_N in the denominator too). Centres c_i = 12 - 2i, s = 10 for
(X, Y, Z, u, v, w); c_i = (12 - 2i)/10, s = 1 for (phi, theta, psi, p, q, r) (E19).

The product of Gaussians is computed as exp of a sum, shifted by its maximum before the
exponential: the same normalised values as (8), without underflow far from the centres.

Output (E4): phi_hat = Lambda^-1 omega_hat^T Xi (a 3-vector, Lambda = lam I).
Adaptive law (E4): d omega_hat/dt = gamma Xi (e^3)^T Lambda^-1 - xi omega_hat  (11 x 3).
"""

import math

from helisitl.core.jit import njit

N_RULES = 11
N_INPUTS = 6


@njit
def basis_into(x, first, centres, width, out):
    """Normalised firing strengths Xi (N_RULES) of the inputs x[first:first+6]."""
    inv_s2 = 1.0 / (width * width)
    top = -math.inf
    for i in range(N_RULES):
        acc = 0.0
        for j in range(N_INPUTS):
            d = x[first + j] - centres[i]
            acc -= d * d * inv_s2
        out[i] = acc
        if acc > top:
            top = acc
    total = 0.0
    for i in range(N_RULES):
        out[i] = math.exp(out[i] - top)
        total += out[i]
    for i in range(N_RULES):
        out[i] /= total


@njit
def output(weights, first, xi, lam, k):
    """Component k of Lambda^-1 omega_hat^T Xi; weights are stored row major (rule, axis)."""
    acc = 0.0
    for i in range(N_RULES):
        acc += weights[first + 3 * i + k] * xi[i]
    return acc / lam


@njit
def adapt(weights, first, xi, e_cubed, gamma, leak, lam, dt):
    """Euler step of (56)/(78): omega_hat += dt (gamma Xi e^3/Lambda - xi omega_hat)."""
    for i in range(N_RULES):
        for k in range(3):
            idx = first + 3 * i + k
            weights[idx] += dt * (gamma * xi[i] * e_cubed[k] / lam - leak * weights[idx])
