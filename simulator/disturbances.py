"""Section 5 disturbances: external d1(t), d2(t) and the diffusion gains G_V, G_mu (E21, E23).

d1, d2 are sums of sinusoids (signal rows, data in the scenario). G_V and G_mu are
state-dependent and diagonal (E21): dV gets diag(G_V) dW_V, dmu gets diag(G_mu) dW_mu, with
two independent 3-D Wiener processes; psi in rad.
"""

import math

from helisitl.core.jit import njit
from helisitl.core.signal_eval import evaluate


@njit
def external(table, t):
    """(d_x, d_y, d_z) at time t from a (3, SIGNAL_WIDTH) table."""
    return (evaluate(table[0], t), evaluate(table[1], t), evaluate(table[2], t))


@njit
def g_v(gv, x):
    """G_V = [a*Y*psi, b*cos(c*psi), e*sin(f*Z)] (Section 5)."""
    return (gv[0] * x[1] * x[8], gv[1] * math.cos(gv[2] * x[8]), gv[3] * math.sin(gv[4] * x[2]))


@njit
def g_mu(gmu, x):
    """G_mu = [a*u*w, 0, b*sin(c*w)] (Section 5)."""
    return (gmu[0] * x[3] * x[5], 0.0, gmu[1] * math.sin(gmu[2] * x[5]))
