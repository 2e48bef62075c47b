"""Cascaded PID baseline: position -> velocity -> attitude -> body rate, the structure of
ArduPilot's traditional-helicopter and PX4's multicopter controllers (not the paper's design).

Front end shared with the proposed scheme so that every controller tracks the same safe
reference and is scored against it: the SPA (Sec. 3.1, E8) clamps the desired position into
the shrunk boundaries and the position DSC (14), E5, smooths it into P_r with the feed-forward
velocity P_r' = r - sigma1 (P_r - P_c) and acceleration P_r'' ~ (sigma1^2 - sigma2)(P_r - P_c)
(E5, with r ~ P_c'); the attitude reference likewise. Per axis:

    v_c   = P_r' + sat(kp_pos (P_r - P), v_max)                              position P
    a_c   = sat(P_r'' + kp_vel e_v + ki_vel I_v + kd_vel D(e_v), a_max)        velocity PID, e_v = v_c - V
    Sigma_1 = m (a_c - G)  --(60), E14, M5-->  T_mr, phi_d, theta_d       thrust and attitude extraction
    Omega_c = SPA(Omega_d) --attitude DSC--> Omega_r, Omega_r'            the attitude bounds as output limits
    mu_c  = sat(H^-1 (Omega_r' + kp_att (Omega_r - Omega)), rate_max)     attitude P, E11
    Sigma_2 = J sat(kp_rate e_mu + ki_rate I_mu + kd_rate D(e_mu))          rate PID, e_mu = mu_c - mu

Z has its own position and velocity gains (thrust acts directly, tilt does not). D(e) is a
filtered derivative, s w_d/(s + w_d), one low-pass state per axis. Anti-windup: conditional
integration (an integrator stops while its output is saturated in the direction of the error)
and a clamp on the integral term (i_vel_max, i_rate_max). The command limits of the actuators
apply afterwards as for every controller. Logged like the backstepping scheme: alpha1 = v_c,
alpha2 = the Euler-rate command, d1_hat/d2_hat = -(integral terms), the disturbance the
integrators have absorbed; rho, FLS outputs = 0.

Gains: tuned by bench/tune_pid.py (seeded random search + coordinate descent on the score of
helisitl/run/compare.py, the same objective the comparison reports); the result is FIELDS.
"""

import math

from helisitl.core import ctrl_layout as layout  # the REF_/O_ offsets of the controller's buffers
from helisitl.core.jit import njit
from helisitl.core.kinematics import body_rates

from ..paper import dsc
from ..paper.extraction import attitude_and_thrust
from ..paper.spa import safe_value

FIELDS = {  # tuned: .venv/bin/python bench/tune_pid.py (defaults; 243 evaluations), 4 significant digits
    "pid_kp_pos": 2.667, "pid_kp_vel": 3.453, "pid_ki_vel": 2.826, "pid_kd_vel": 0.04424,
    "pid_kp_posz": 7.999, "pid_kp_velz": 10.23, "pid_ki_velz": 0.2139,
    "pid_kp_att": 7.755, "pid_kp_rate": 19.51, "pid_ki_rate": 34.05, "pid_kd_rate": 0.01208,
    # limits: physical choices, not tuned
    "pid_d_filter": 30.0,  # rad/s, derivative low-pass
    "pid_vel_max": 5.0, "pid_acc_max": 6.0, "pid_i_vel_max": 3.0,  # m/s, m/s^2, m/s^2
    "pid_rate_max": 2.0, "pid_i_rate_max": 20.0,  # rad/s, rad/s^2
}  # fmt: skip

# internal state (within the controller's state array)
P_DSC_POS = 0  # zeta_r (3), r (3)
P_DSC_ATT = 6
P_INT_VEL = 12
P_INT_RATE = 15
P_LP_VEL = 18  # derivative low-pass states
P_LP_RATE = 21
STATE_USED = 24


@njit
def _sat(x, limit):
    return min(max(x, -limit), limit)


@njit
def _reference_rates(zeta_r, r, zeta_c, sigma1, sigma2):
    """(zeta_r', zeta_r'') of the DSC output (E5): zeta_r' = r - sigma1 (zeta_r - zeta_c) and, with
    r ~ zeta_c', zeta_r'' ~ (sigma1^2 - sigma2) (zeta_r - zeta_c)."""
    err = zeta_r - zeta_c
    return r - sigma1 * err, (sigma1 * sigma1 - sigma2) * err


@njit
def _integrate(state, i, err, ki, saturated_sign, limit, dt):
    """Conditional integration with a clamp on ki * I (anti-windup)."""
    if saturated_sign * err > 0.0 or ki <= 0.0:
        return
    state[i] = _sat(state[i] + err * dt, limit / ki)


@njit
def step(meas, refs, g, state, dt, initialise, out):
    """Fill ``out`` (the controller's layout) with the PID command; advance the states by dt."""
    lo = layout
    for k in range(3):
        low, up, desired = refs[lo.REF_LOW + k], refs[lo.REF_UP + k], refs[lo.REF_POS_D + k]
        pos_c = safe_value(desired, low, up, g.spa_h_pos) if g.use_spa else desired
        if initialise:
            state[P_DSC_POS + k], state[P_DSC_POS + 3 + k] = pos_c, 0.0
            state[P_INT_VEL + k] = 0.0
            state[P_LP_VEL + k] = 0.0
        pos_r, r_pos = state[P_DSC_POS + k], state[P_DSC_POS + 3 + k]
        vel_r, acc_r = _reference_rates(pos_r, r_pos, pos_c, g.dsc_pos_sigma1, g.dsc_pos_sigma2)
        kp_pos = g.pid_kp_posz if k == 2 else g.pid_kp_pos
        kp_vel = g.pid_kp_velz if k == 2 else g.pid_kp_vel
        ki_vel = g.pid_ki_velz if k == 2 else g.pid_ki_vel
        z1 = meas[k] - pos_r
        v_c = vel_r + _sat(-kp_pos * z1, g.pid_vel_max)
        ev = v_c - meas[3 + k]
        if initialise:
            state[P_LP_VEL + k] = ev
        deriv = g.pid_d_filter * (ev - state[P_LP_VEL + k])
        raw = acc_r + kp_vel * ev + ki_vel * state[P_INT_VEL + k] + g.pid_kd_vel * deriv
        a_cmd = _sat(raw, g.pid_acc_max)
        sat_v = 0.0 if raw == a_cmd else math.copysign(1.0, raw)
        out[lo.O_POS_D + k], out[lo.O_POS_C + k], out[lo.O_POS_R + k] = desired, pos_c, pos_r
        out[lo.O_PLOW + k], out[lo.O_PUP + k] = low, up
        out[lo.O_Z1 + k], out[lo.O_E1 + k], out[lo.O_ALPHA1 + k] = z1, z1, v_c
        out[lo.O_Z2 + k], out[lo.O_E2 + k] = meas[3 + k] - v_c, meas[3 + k] - v_c
        out[lo.O_RHO1 + k], out[lo.O_FLS1 + k] = 0.0, 0.0
        out[lo.O_D1 + k] = -ki_vel * state[P_INT_VEL + k]
        out[lo.O_FORCE + k] = g.mass * (a_cmd - (g.g if k == 2 else 0.0))
        if dt > 0.0:
            state[P_DSC_POS + k], state[P_DSC_POS + 3 + k] = dsc.advance(
                pos_r, r_pos, pos_c, g.dsc_pos_sigma1, g.dsc_pos_sigma2, dt
            )
            state[P_LP_VEL + k] += dt * g.pid_d_filter * (ev - state[P_LP_VEL + k])
            _integrate(state, P_INT_VEL + k, ev, ki_vel, sat_v, g.pid_i_vel_max, dt)
    phi_d, theta_d, thrust = attitude_and_thrust(
        out[lo.O_FORCE], out[lo.O_FORCE + 1], out[lo.O_FORCE + 2], meas[8], meas[6], meas[7],
        g.vertical_floor * g.mass * g.g)  # fmt: skip
    out[lo.O_THRUST] = thrust
    att_d = (phi_d, theta_d, refs[lo.REF_PSI_D])
    for k in range(3):
        low, up = refs[lo.REF_LOW + 3 + k], refs[lo.REF_UP + 3 + k]
        att_c = safe_value(att_d[k], low, up, g.spa_h_att) if g.use_spa_attitude else att_d[k]
        if initialise:
            state[P_DSC_ATT + k], state[P_DSC_ATT + 3 + k] = att_c, 0.0
        att_r, r_att = state[P_DSC_ATT + k], state[P_DSC_ATT + 3 + k]
        rate_r = _reference_rates(att_r, r_att, att_c, g.dsc_att_sigma1, g.dsc_att_sigma2)[0]
        z3 = meas[6 + k] - att_r
        out[lo.O_ATT_D + k], out[lo.O_ATT_C + k], out[lo.O_ATT_R + k] = att_d[k], att_c, att_r
        out[lo.O_ALOW + k], out[lo.O_AUP + k] = low, up
        out[lo.O_Z3 + k], out[lo.O_E3 + k], out[lo.O_RHO3 + k] = z3, z3, 0.0
        out[lo.O_ALPHA2 + k] = rate_r - g.pid_kp_att * z3
        if dt > 0.0:
            state[P_DSC_ATT + k], state[P_DSC_ATT + 3 + k] = dsc.advance(
                att_r, r_att, att_c, g.dsc_att_sigma1, g.dsc_att_sigma2, dt
            )
    mu_c = body_rates(meas[6], meas[7], out[lo.O_ALPHA2], out[lo.O_ALPHA2 + 1], out[lo.O_ALPHA2 + 2])
    inertia = (g.jx, g.jy, g.jz)
    for k in range(3):
        mc = _sat(mu_c[k], g.pid_rate_max)
        if initialise:
            state[P_INT_RATE + k] = 0.0
        em = mc - meas[9 + k]
        if initialise:
            state[P_LP_RATE + k] = em
        deriv = g.pid_d_filter * (em - state[P_LP_RATE + k])
        raw = inertia[k] * (g.pid_kp_rate * em + g.pid_ki_rate * state[P_INT_RATE + k] + g.pid_kd_rate * deriv)
        tau = _sat(raw, g.torque_max)
        sat_r = 0.0 if raw == tau else math.copysign(1.0, raw)
        out[lo.O_MU_C + k] = mc
        out[lo.O_Z4 + k], out[lo.O_E4 + k] = meas[9 + k] - mc, meas[9 + k] - mc
        out[lo.O_FLS2 + k] = 0.0
        out[lo.O_D2 + k] = -g.pid_ki_rate * state[P_INT_RATE + k]
        out[lo.O_TORQUE + k] = tau
        if dt > 0.0:
            state[P_LP_RATE + k] += dt * g.pid_d_filter * (em - state[P_LP_RATE + k])
            _integrate(state, P_INT_RATE + k, em, g.pid_ki_rate, sat_r, g.pid_i_rate_max, dt)
