"""The stochastic 6-DOF helicopter model, eq. (1)-(3), stepped by Euler-Maruyama.

State x (12 floats): P = (X, Y, Z) NED position [0:3], V NED velocity [3:6],
Omega = (phi, theta, psi) ZYX Euler angles [6:9], mu = (p, q, r) body rates [9:12].
Command (4 floats): main-rotor thrust T_mr >= 0 along body -z, torques (Sigma_X, Sigma_Y,
Sigma_Z) (roll, pitch, yaw moment, M4).

    dP     = V dt
    dV     = (R(Omega) [0, 0, -T]/m + G + d1(t)) dt + diag(G_V) dW_V
    dOmega = H(Omega) mu dt
    dmu    = (-J^-1 (mu x J mu) + J^-1 Sigma_2 + d2(t)) dt + diag(G_mu) dW_mu   (E3)

m and J are the true values (E22), so Delta f_V and Delta f_mu of (1) arise from the gap
to the controller's nominal model instead of being injected. ``dw`` holds six standard
normal draws (V then mu); the caller owns the seeded generator, which keeps this function
pure and lets one pre-drawn noise array serve the in-process and the multi-process run.
"""

import math

import numpy as np

from helisitl.core.jit import njit
from helisitl.core.kinematics import euler_rates, gyroscopic, thrust_direction

from .disturbances import external, g_mu, g_v

STATE_SIZE = 12
COMMAND_SIZE = 4


@njit
def limit_command(cmd, p):
    """Actuator limits: 0 <= T <= thrust_max, |Sigma_i| <= torque_max."""
    thrust = min(max(cmd[0], 0.0), p.thrust_max)
    lim = p.torque_max
    return (thrust, min(max(cmd[1], -lim), lim), min(max(cmd[2], -lim), lim), min(max(cmd[3], -lim), lim))


@njit
def step_into(x, cmd, t, dt, dw, p, out):
    """One Euler-Maruyama step of length dt from time t; writes the new state into ``out``."""
    thrust, tx, ty, tz = limit_command(cmd, p)
    bx, by, bz = thrust_direction(x[6], x[7], x[8])
    d1x, d1y, d1z = external(p.d1, t)
    d2x, d2y, d2z = external(p.d2, t)
    _advance(x, thrust, tx, ty, tz, bx, by, bz, d1x, d1y, d1z, d2x, d2y, d2z, dt, dw, p, out)


@njit
def _advance(x, thrust, tx, ty, tz, bx, by, bz, d1x, d1y, d1z, d2x, d2y, d2z, dt, dw, p, out):
    """The step itself, given the limited command, the thrust direction and d1, d2 at t."""
    phi, theta, psi = x[6], x[7], x[8]
    pr, qr, rr = x[9], x[10], x[11]
    gvx, gvy, gvz = g_v(p.gv, x)
    gmx, gmy, gmz = g_mu(p.gmu, x)
    sq = math.sqrt(dt)
    a = -thrust / p.mass
    ax = a * bx + d1x
    ay = a * by + d1y
    az = a * bz + p.g + d1z
    dphi, dtheta, dpsi = euler_rates(phi, theta, pr, qr, rr)
    gx, gy, gz = gyroscopic(p.jx, p.jy, p.jz, pr, qr, rr)
    out[0] = x[0] + x[3] * dt
    out[1] = x[1] + x[4] * dt
    out[2] = x[2] + x[5] * dt
    out[3] = x[3] + ax * dt + gvx * sq * dw[0]
    out[4] = x[4] + ay * dt + gvy * sq * dw[1]
    out[5] = x[5] + az * dt + gvz * sq * dw[2]
    out[6] = phi + dphi * dt
    out[7] = theta + dtheta * dt
    out[8] = psi + dpsi * dt
    out[9] = pr + (-gx + tx / p.jx + d2x) * dt + gmx * sq * dw[3]
    out[10] = qr + (-gy + ty / p.jy + d2y) * dt + gmy * sq * dw[4]
    out[11] = rr + (-gz + tz / p.jz + d2z) * dt + gmz * sq * dw[5]


@njit
def step_and_truth_into(x, cmd, t, dt, dw, p, out, truth):
    """:func:`truth_into` then :func:`step_into` of the same (x, cmd, t), with the disturbances and the
    thrust direction evaluated once (the closed loop needs both; the same floats as the two calls)."""
    thrust, tx, ty, tz = limit_command(cmd, p)
    bx, by, bz = thrust_direction(x[6], x[7], x[8])
    d1x, d1y, d1z = external(p.d1, t)
    d2x, d2y, d2z = external(p.d2, t)
    _truth(x, thrust, tx, ty, tz, bx, by, bz, d1x, d1y, d1z, d2x, d2y, d2z, p, truth)
    _advance(x, thrust, tx, ty, tz, bx, by, bz, d1x, d1y, d1z, d2x, d2y, d2z, dt, dw, p, out)


@njit
def step(x, cmd, t, dt, dw, p):
    """Pure form of :func:`step_into`: ``step(state, command, t, dt, dw, params) -> state``."""
    out = np.empty(STATE_SIZE)
    step_into(x, cmd, t, dt, dw, p, out)
    return out


@njit
def truth_into(x, cmd, t, p, out):
    """What the observer should find (HELI_SIM_TRUTH): d1, d2 and the model-uncertainty terms.

    out[0:3] = d1(t), out[3:6] = d2(t),
    out[6:9] = Delta f_V  = (1/m_true - 1/m) R F_V                                    (E22)
    out[9:12] = Delta f_mu = (J_t^-1 - J^-1) Sigma_2 - J_t^-1(mu x J_t mu) + J^-1(mu x J mu)
    """
    thrust, tx, ty, tz = limit_command(cmd, p)
    d1x, d1y, d1z = external(p.d1, t)
    d2x, d2y, d2z = external(p.d2, t)
    bx, by, bz = thrust_direction(x[6], x[7], x[8])
    _truth(x, thrust, tx, ty, tz, bx, by, bz, d1x, d1y, d1z, d2x, d2y, d2z, p, out)


@njit
def _truth(x, thrust, tx, ty, tz, bx, by, bz, d1x, d1y, d1z, d2x, d2y, d2z, p, out):
    k = -thrust * (1.0 / p.mass - 1.0 / p.mass_nominal)
    gtx, gty, gtz = gyroscopic(p.jx, p.jy, p.jz, x[9], x[10], x[11])
    gnx, gny, gnz = gyroscopic(p.jx_nominal, p.jy_nominal, p.jz_nominal, x[9], x[10], x[11])
    out[0], out[1], out[2] = d1x, d1y, d1z
    out[3], out[4], out[5] = d2x, d2y, d2z
    out[6], out[7], out[8] = k * bx, k * by, k * bz
    out[9] = tx * (1.0 / p.jx - 1.0 / p.jx_nominal) - gtx + gnx
    out[10] = ty * (1.0 / p.jy - 1.0 / p.jy_nominal) - gty + gny
    out[11] = tz * (1.0 / p.jz - 1.0 / p.jz_nominal) - gtz + gnz


LOST_DISTANCE = 1000.0  # m from the origin on any axis: the vehicle has left the simulated world


@njit
def lost(x):
    for i in range(STATE_SIZE):
        if not np.isfinite(x[i]):
            return True
    return abs(x[0]) > LOST_DISTANCE or abs(x[1]) > LOST_DISTANCE or abs(x[2]) > LOST_DISTANCE
