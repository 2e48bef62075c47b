"""The whole controller as one compiled step: SPA -> DSC -> command filters -> fixed-time laws.

Data flow per step (Figure 2 of the paper, with the ERRATA corrections):

    P_d --SPA--> P_c --DSC(14)--> P_r --CF(26)--> delta1 ; e1 = P - delta1 - rho1
    alpha1 (44) --CF(27)--> delta2 ; e2 = V - delta2 - rho2
    Sigma_1 (57) with FLS_1, HODO_1 --(60)--> T_mr, Omega_d
    Omega_d --SPA--> Omega_c --DSC--> Omega_r --CF(28)--> delta3 ; e3 = Omega - delta3 - rho3
    alpha2 (66) -> mu_c = H^-1 alpha2 (E11) --CF(29)--> delta4 ; e4 = mu - delta4 - rho4
    Sigma_2 (79) with FLS_2, HODO_2 ; limits ; wire normalisation
    then every internal state advances one explicit Euler step of dt.

Other controllers (autopilot/registry.py): ``g.observer`` puts the NDO of [25] (ndo.py) or the
FTDO of [43] (ftdo.py) in the HODO's place (``_observer_*``, same state slots); ``g.law`` = PID
runs the cascaded PID baseline (pid.py) instead, sharing only ``_actuate``.

Departures from the paper (README, "The paper, as implemented"), each 0 = off in the gains: R1 a
boundary layer on the sig^0.2 terms (fixed_time), R2 the HODO estimate low-passed before (57) and
(79) (the logged d1_hat/d2_hat stay the observer's own), R3 rate limits on CF(28)/(29), R4 an
absolute floor on the SPA angle margin, R5 low-passes of the horizontal Sigma_1 or e2 (tried, off).

``init`` follows M3: each filter/DSC state is set to its own input as the sequence reaches it
(delta1 = P_r(0), delta2 = alpha1(0), delta3 = Omega_r(0), delta4 = (H^-1 alpha2)(0)),
D_hat(0) = 0, omega_hat(0) = 0, rho(0) = 0. Init and step are one code path with a flag.

Arrays: ``meas`` (12) is the measured state (layout of simulator.dynamics), ``refs`` (16) the
references at time t (REF_*), ``state`` the internal state (S_*), ``cmd`` (4) receives the
command as the actuator will apply it, ``out`` (OUT_SIZE) every internal signal for the log
(the field order of HELI_CTRL_POS then HELI_CTRL_ATT). The REF_* and O_* offsets are
:mod:`helisitl.core.ctrl_layout`'s, shared with the PID law and the readers of ``out``.
"""

import math

import numpy as np

# the buffers' layout (helisitl.core.ctrl_layout); ``X as X``: still importable from here
from helisitl.core.ctrl_layout import ATT_FIELDS as ATT_FIELDS
from helisitl.core.ctrl_layout import (
    O_ALOW,
    O_ALPHA1,
    O_ALPHA2,
    O_ATT_C,
    O_ATT_D,
    O_ATT_R,
    O_AUP,
    O_D1,
    O_D2,
    O_E1,
    O_E2,
    O_E3,
    O_E4,
    O_FLS1,
    O_FLS2,
    O_FORCE,
    O_MU_C,
    O_PLOW,
    O_POS_C,
    O_POS_D,
    O_POS_R,
    O_PUP,
    O_RHO1,
    O_RHO3,
    O_THRUST,
    O_TORQUE,
    O_Z1,
    O_Z2,
    O_Z3,
    O_Z4,
    OUT_SIZE,
    REF_LOW,
    REF_POS_D,
    REF_PSI_D,
    REF_UP,
)
from helisitl.core.ctrl_layout import POS_FIELDS as POS_FIELDS
from helisitl.core.ctrl_layout import POS_SIZE as POS_SIZE
from helisitl.core.ctrl_layout import REF_SIZE as REF_SIZE
from helisitl.core.jit import njit
from helisitl.core.kinematics import body_rates, gyroscopic, h_matrix, thrust_direction
from helisitl.core.wire_state import denormalise_command, normalise_command

from ..paper import command_filter, dsc, fls, hodo
from ..paper.compensation import rho_attitude_rate, rho_decay_rate, rho_position_rate
from ..paper.extraction import attitude_and_thrust
from ..paper.fixed_time import force, row_power_sum, torque, virtual_euler_rate, virtual_velocity
from ..paper.spa import safe_value, safe_value_min_margin
from . import ftdo, ndo, pid
from .registry import LAW_PID, OBSERVER_FTDO, OBSERVER_NDO

# internal state
S_DSC_POS = 0  # zeta_r (3) then r_zeta (3)
S_DSC_ATT = 6
S_CF1, S_CF2, S_CF3, S_CF4 = 12, 18, 24, 30  # delta (3) then eta (3)
S_RHO1, S_RHO2, S_RHO3, S_RHO4 = 36, 39, 42, 45
S_W1 = 48  # omega_hat_1, 11 x 3 row major
S_W2 = S_W1 + 3 * fls.N_RULES
S_HODO1 = S_W2 + 3 * fls.N_RULES  # eta per axis: 3 x MAX_ORDER
S_HODO2 = S_HODO1 + 3 * hodo.MAX_ORDER
S_HODO1F = S_HODO2 + 3 * hodo.MAX_ORDER  # R2 output filters of the observers (3 each)
S_HODO2F = S_HODO1F + 3
S_FORCE_F = S_HODO2F + 3  # R5 low-passed horizontal force (2), then this step's unfiltered one (2)
S_E2F = S_FORCE_F + 4  # R5 low-passed horizontal e2 (2)
STATE_SIZE = S_E2F + 2

WORK_SIZE = 2 * fls.N_RULES + 4  # two FLS bases, then the normalised controls


@njit
def _start_at(state, base, k, value):
    """M3 initialisation of a DSC or command filter: output = its input, rate/eta = 0."""
    state[base + k] = value
    state[base + 3 + k] = 0.0


# -- the disturbance observer of loop 1 (x = V) or 2 (x = mu): HODO, NDO [25] or FTDO [43], by g.observer
@njit
def _hodo_scale(g, loop, base):
    """The HODO's per-axis bandwidth factor c_i (hodo.gain) of the axis whose chain starts at ``base``."""
    if loop == 1:
        return g.hodo_bw1[(base - S_HODO1) // hodo.MAX_ORDER]
    return g.hodo_bw2[(base - S_HODO2) // hodo.MAX_ORDER]


@njit
def _observer_initialise(g, state, base, loop, x):
    if g.observer == OBSERVER_NDO:
        ndo.initialise(state, base, g.ndo_l1 if loop == 1 else g.ndo_l2, x)
    elif g.observer == OBSERVER_FTDO:
        ftdo.initialise(state, base, x)
    else:
        hodo.initialise(state, base, g.hodo_order, g.hodo_k1 if loop == 1 else g.hodo_k2, x, _hodo_scale(g, loop, base))


@njit
def _observer_estimate(g, state, base, loop, x):
    if g.observer == OBSERVER_NDO:
        return ndo.estimate(state, base, g.ndo_l1 if loop == 1 else g.ndo_l2, x)
    if g.observer == OBSERVER_FTDO:
        return ftdo.estimate(state, base)
    return hodo.estimate(state, base, 0, g.hodo_k1 if loop == 1 else g.hodo_k2, x, _hodo_scale(g, loop, base))


@njit
def _observer_advance(g, state, base, loop, x, drift, phi_hat, dt):
    if g.observer == OBSERVER_NDO:
        ndo.advance(state, base, g.ndo_l1 if loop == 1 else g.ndo_l2, x, drift, phi_hat, dt)
    elif g.observer == OBSERVER_FTDO:
        l_a, l_b = (g.ftdo_l11, g.ftdo_l12) if loop == 1 else (g.ftdo_l21, g.ftdo_l22)
        ftdo.advance(state, base, l_a, l_b, g.ftdo_a, g.ftdo_b, x, drift, phi_hat, dt)
    else:
        hodo.advance(
            state,
            base,
            g.hodo_order,
            g.hodo_k1 if loop == 1 else g.hodo_k2,
            x,
            drift,
            phi_hat,
            dt,
            _hodo_scale(g, loop, base),
        )


@njit
def _position_loop(meas, refs, g, state, out, initialise):
    """SPA + DSC + CF(26) + alpha1 (44) + CF(27): fills pos_*, z1, e1, alpha1, z2, e2."""
    for k in range(3):
        low, up, desired = refs[REF_LOW + k], refs[REF_UP + k], refs[REF_POS_D + k]
        pos_c = safe_value(desired, low, up, g.spa_h_pos) if g.use_spa else desired
        if initialise:
            _start_at(state, S_DSC_POS, k, pos_c)
        pos_r = state[S_DSC_POS + k]
        if initialise:
            _start_at(state, S_CF1, k, pos_r)
        z1 = meas[k] - state[S_CF1 + k]
        e1 = z1 - state[S_RHO1 + k]
        rate1 = command_filter.rate(state[S_CF1 + 3 + k], g.gamma1)
        alpha1 = virtual_velocity(e1, state[S_RHO1 + k], rate1, g.h11, g.h12, g.j_exp, g.l_exp, g.k_rho1,
                                  g.sig_layer1)  # fmt: skip
        if initialise:
            _start_at(state, S_CF2, k, alpha1)
        z2 = meas[3 + k] - state[S_CF2 + k]
        out[O_POS_D + k], out[O_POS_C + k], out[O_POS_R + k] = desired, pos_c, pos_r
        out[O_PLOW + k], out[O_PUP + k] = low, up
        out[O_Z1 + k], out[O_E1 + k], out[O_ALPHA1 + k] = z1, e1, alpha1
        out[O_Z2 + k], out[O_E2 + k] = z2, z2 - state[S_RHO2 + k]
        out[O_RHO1 + k] = state[S_RHO1 + k]


@njit
def _norm4(a, b, c):
    s = a * a + b * b + c * c
    return s * s


@njit
def _force_and_attitude(meas, refs, g, state, out, xi1, initialise):
    """FLS_1, HODO_1, Sigma_1 (57), extraction (60): fills fls1, d1_hat, force, thrust, att_d."""
    gvx = g.gv[0] * meas[1] * meas[8]
    gvy = g.gv[1] * math.cos(g.gv[2] * meas[8])
    gvz = g.gv[3] * math.sin(g.gv[4] * meas[2])
    ito = g.ito_coef * _norm4(gvx, gvy, gvz)
    if g.use_fls:
        fls.basis_into(meas, 0, g.fls_centres1, g.fls_width1, xi1)
    for k in range(3):
        if initialise and g.use_hodo:
            _observer_initialise(g, state, S_HODO1 + k * hodo.MAX_ORDER, 1, meas[3 + k])
        phi_hat = fls.output(state, S_W1, xi1, g.lambda1, k) if g.use_fls else 0.0
        d_hat = _observer_estimate(g, state, S_HODO1 + k * hodo.MAX_ORDER, 1, meas[3 + k]) if g.use_hodo else 0.0
        d_used = state[S_HODO1F + k] if g.use_hodo and g.hodo_filter1 > 0.0 else d_hat  # R2
        gravity = g.g if k == 2 else 0.0
        rate2 = command_filter.rate(state[S_CF2 + 3 + k], g.gamma2)
        e2 = out[O_E2 + k]
        if g.e2_filter > 0.0 and k < 2:  # R5: the horizontal velocity error through a first-order low-pass
            if initialise:
                state[S_E2F + k] = e2
            e2 = state[S_E2F + k]
        out[O_FORCE + k] = force(g.mass, e2, state[S_RHO2 + k], rate2, gravity, phi_hat, d_used,
                                 g.h21, g.h22, g.j_exp, g.l_exp, g.k_rho2, g.lambda1, ito, g.sig_layer2)  # fmt: skip
        out[O_FLS1 + k], out[O_D1 + k] = phi_hat, d_hat
    if g.force_filter > 0.0:  # R5: the horizontal force through a first-order low-pass before (60)
        for k in range(2):
            if initialise:
                state[S_FORCE_F + k] = out[O_FORCE + k]
            state[S_FORCE_F + 2 + k] = out[O_FORCE + k]
            out[O_FORCE + k] = state[S_FORCE_F + k]
    phi_d, theta_d, thrust = attitude_and_thrust(
        out[O_FORCE], out[O_FORCE + 1], out[O_FORCE + 2], meas[8], meas[6], meas[7],
        g.vertical_floor * g.mass * g.g,
    )  # fmt: skip
    out[O_THRUST] = thrust
    out[O_ATT_D], out[O_ATT_D + 1], out[O_ATT_D + 2] = phi_d, theta_d, refs[REF_PSI_D]


@njit
def _attitude_loop(meas, refs, g, state, out, initialise):
    """SPA + DSC on Omega_d, CF(28), alpha2 (66), mu_c = H^-1 alpha2, CF(29): fills att_*, e3, e4."""
    hm = h_matrix(meas[6], meas[7])
    for k in range(3):
        low, up = refs[REF_LOW + 3 + k], refs[REF_UP + 3 + k]
        att_c = (safe_value_min_margin(out[O_ATT_D + k], low, up, g.spa_h_att, g.spa_min_att_deg * math.pi / 180.0)
                 if g.use_spa_attitude else out[O_ATT_D + k])  # R4  # fmt: skip
        if initialise:
            _start_at(state, S_DSC_ATT, k, att_c)
        att_r = state[S_DSC_ATT + k]
        if initialise:
            _start_at(state, S_CF3, k, att_r)
        z3 = meas[6 + k] - state[S_CF3 + k]
        e3 = z3 - state[S_RHO3 + k]
        rate3 = command_filter.rate(state[S_CF3 + 3 + k], g.gamma3)
        row = row_power_sum(hm[3 * k], hm[3 * k + 1], hm[3 * k + 2])
        out[O_ALPHA2 + k] = virtual_euler_rate(e3, state[S_RHO3 + k], rate3, row, g.h31, g.h32,
                                               g.j_exp, g.l_exp, g.k_rho3, g.sig_layer3)  # fmt: skip
        out[O_ATT_C + k], out[O_ATT_R + k] = att_c, att_r
        out[O_ALOW + k], out[O_AUP + k] = low, up
        out[O_Z3 + k], out[O_E3 + k], out[O_RHO3 + k] = z3, e3, state[S_RHO3 + k]
    mu_c = body_rates(meas[6], meas[7], out[O_ALPHA2], out[O_ALPHA2 + 1], out[O_ALPHA2 + 2])
    for k in range(3):
        out[O_MU_C + k] = mu_c[k]
        if initialise:
            _start_at(state, S_CF4, k, mu_c[k])
        z4 = meas[9 + k] - state[S_CF4 + k]
        out[O_Z4 + k], out[O_E4 + k] = z4, z4 - state[S_RHO4 + k]


@njit
def _torque(meas, g, state, out, xi2, initialise):
    """FLS_2, HODO_2, Sigma_2 (79): fills fls2, d2_hat, torque."""
    gmx = g.gmu[0] * meas[3] * meas[5]
    gmz = g.gmu[1] * math.sin(g.gmu[2] * meas[5])
    ito = g.ito_coef * _norm4(gmx, 0.0, gmz)
    gyro = gyroscopic(g.jx, g.jy, g.jz, meas[9], meas[10], meas[11])
    inertia = (g.jx, g.jy, g.jz)
    if g.use_fls:
        fls.basis_into(meas, 6, g.fls_centres2, g.fls_width2, xi2)
    for k in range(3):
        if initialise and g.use_hodo:
            _observer_initialise(g, state, S_HODO2 + k * hodo.MAX_ORDER, 2, meas[9 + k])
        phi_hat = fls.output(state, S_W2, xi2, g.lambda2, k) if g.use_fls else 0.0
        d_hat = _observer_estimate(g, state, S_HODO2 + k * hodo.MAX_ORDER, 2, meas[9 + k]) if g.use_hodo else 0.0
        d_used = state[S_HODO2F + k] if g.use_hodo and g.hodo_filter2 > 0.0 else d_hat  # R2
        rate4 = command_filter.rate(state[S_CF4 + 3 + k], g.gamma4)
        out[O_TORQUE + k] = torque(inertia[k], out[O_E4 + k], state[S_RHO4 + k], rate4, gyro[k], phi_hat, d_used,
                                   g.h41, g.h42, g.j_exp, g.l_exp, g.k_rho4, g.lambda2, ito, g.sig_layer4)  # fmt: skip
        out[O_FLS2 + k], out[O_D2 + k] = phi_hat, d_hat


@njit
def _actuate(g, out, cmd, controls):
    """Limits, then the float32 normalisation of the wire: ``cmd`` is what the plant will apply."""
    cmd[0] = min(max(out[O_THRUST], 0.0), g.thrust_max)
    for k in range(3):
        cmd[1 + k] = min(max(out[O_TORQUE + k], -g.torque_max), g.torque_max)
    normalise_command(cmd, g.thrust_fullscale, g.torque_fullscale, controls)
    denormalise_command(controls, g.thrust_fullscale, g.torque_fullscale, cmd)


@njit
def _observer_rate(g, state, base, loop, x):
    """The observer's estimate of dD/dt: the HODO's second output; the NDO and FTDO have none (0)."""
    if g.observer == OBSERVER_NDO or g.observer == OBSERVER_FTDO:
        return 0.0
    return hodo.estimate(state, base, 1, g.hodo_k1 if loop == 1 else g.hodo_k2, x, _hodo_scale(g, loop, base))


@njit
def _advance_output_filters(meas, g, state, k, dt):
    """R2: D_f' = w_f (D_hat - D_f) + D_hat', from the observer state before its own step (whichever
    observer sits in the HODO's place: the filter belongs to the laws (57), (79), not to the HODO)."""
    if g.hodo_filter1 > 0.0:
        first = S_HODO1 + k * hodo.MAX_ORDER
        state[S_HODO1F + k] = hodo.advance_output_filter(
            state[S_HODO1F + k], _observer_estimate(g, state, first, 1, meas[3 + k]),
            _observer_rate(g, state, first, 1, meas[3 + k]) * g.hodo_filter_ff, g.hodo_filter1, dt)  # fmt: skip
    if g.hodo_filter2 > 0.0:
        first = S_HODO2 + k * hodo.MAX_ORDER
        state[S_HODO2F + k] = hodo.advance_output_filter(
            state[S_HODO2F + k], _observer_estimate(g, state, first, 2, meas[9 + k]),
            _observer_rate(g, state, first, 2, meas[9 + k]) * g.hodo_filter_ff, g.hodo_filter2, dt)  # fmt: skip


@njit
def _advance(meas, g, state, out, cmd, xi1, xi2, dt):
    """One explicit Euler step of every internal state, with the command actually applied."""
    hm = h_matrix(meas[6], meas[7])
    bx, by, bz = thrust_direction(meas[6], meas[7], meas[8])
    accel = -cmd[0] / g.mass
    drift1 = (accel * bx, accel * by, accel * bz + g.g)  # E16d: R F_V/m + G as delivered
    gyro = gyroscopic(g.jx, g.jy, g.jz, meas[9], meas[10], meas[11])
    drift2 = (-gyro[0] + cmd[1] / g.jx, -gyro[1] + cmd[2] / g.jy, -gyro[2] + cmd[3] / g.jz)
    e2_cubed = (out[O_E2] ** 3, out[O_E2 + 1] ** 3, out[O_E2 + 2] ** 3)
    e4_cubed = (out[O_E4] ** 3, out[O_E4 + 1] ** 3, out[O_E4 + 2] ** 3)
    # rho3 uses H (rho4 + delta4 - mu_c) with the pre-step values (34), E11
    v = (state[S_RHO4] + state[S_CF4] - out[O_MU_C],
         state[S_RHO4 + 1] + state[S_CF4 + 1] - out[O_MU_C + 1],
         state[S_RHO4 + 2] + state[S_CF4 + 2] - out[O_MU_C + 2])  # fmt: skip
    for k in range(3):
        # position DSC and command filters (26), (27)
        state[S_DSC_POS + k], state[S_DSC_POS + 3 + k] = dsc.advance(
            state[S_DSC_POS + k], state[S_DSC_POS + 3 + k], out[O_POS_C + k],
            g.dsc_pos_sigma1, g.dsc_pos_sigma2, dt)  # fmt: skip
        rho1_rate = rho_position_rate(state[S_RHO1 + k], state[S_RHO2 + k], state[S_CF2 + k],
                                      out[O_ALPHA1 + k], g.k_rho1)  # fmt: skip
        state[S_CF1 + k], state[S_CF1 + 3 + k] = command_filter.advance(
            state[S_CF1 + k], state[S_CF1 + 3 + k], out[O_POS_R + k], g.gamma1, g.nu1, dt
        )
        state[S_CF2 + k], state[S_CF2 + 3 + k] = command_filter.advance(
            state[S_CF2 + k], state[S_CF2 + 3 + k], out[O_ALPHA1 + k], g.gamma2, g.nu2, dt
        )
        state[S_RHO1 + k] += rho1_rate * dt
        state[S_RHO2 + k] += rho_decay_rate(state[S_RHO2 + k], g.k_rho2) * dt
        # attitude DSC and command filters (28), (29)
        state[S_DSC_ATT + k], state[S_DSC_ATT + 3 + k] = dsc.advance(
            state[S_DSC_ATT + k], state[S_DSC_ATT + 3 + k], out[O_ATT_C + k],
            g.dsc_att_sigma1, g.dsc_att_sigma2, dt)  # fmt: skip
        state[S_CF3 + k], state[S_CF3 + 3 + k] = command_filter.advance_limited(
            state[S_CF3 + k], state[S_CF3 + 3 + k], out[O_ATT_R + k], g.gamma3, g.nu3, g.cf3_rate_max, dt
        )  # R3
        state[S_CF4 + k], state[S_CF4 + 3 + k] = command_filter.advance_limited(
            state[S_CF4 + k], state[S_CF4 + 3 + k], out[O_MU_C + k], g.gamma4, g.nu4, g.cf4_rate_max, dt
        )  # R3
        h_dot = hm[3 * k] * v[0] + hm[3 * k + 1] * v[1] + hm[3 * k + 2] * v[2]
        state[S_RHO3 + k] += rho_attitude_rate(state[S_RHO3 + k], h_dot, g.k_rho3) * dt
        state[S_RHO4 + k] += rho_decay_rate(state[S_RHO4 + k], g.k_rho4) * dt
        if g.e2_filter > 0.0 and k < 2:  # R5
            state[S_E2F + k] += g.e2_filter * (out[O_E2 + k] - state[S_E2F + k]) * dt
        if g.force_filter > 0.0 and k < 2:  # R5, input: the unfiltered Sigma_1 of this step
            state[S_FORCE_F + k] += g.force_filter * (state[S_FORCE_F + 2 + k] - state[S_FORCE_F + k]) * dt
        # observers (47), (69), fed with the applied force and torque (E16d)
        if g.use_hodo:
            _advance_output_filters(meas, g, state, k, dt)
            _observer_advance(g, state, S_HODO1 + k * hodo.MAX_ORDER, 1, meas[3 + k], drift1[k], out[O_FLS1 + k], dt)
            _observer_advance(g, state, S_HODO2 + k * hodo.MAX_ORDER, 2, meas[9 + k], drift2[k], out[O_FLS2 + k], dt)
    if g.use_fls:
        fls.adapt(state, S_W1, xi1, e2_cubed, g.fls_gamma1, g.fls_xi1, g.lambda1, dt)
        fls.adapt(state, S_W2, xi2, e4_cubed, g.fls_gamma2, g.fls_xi2, g.lambda2, dt)


@njit
def run_step(meas, refs, g, state, dt, initialise, cmd, out, work):
    """Compute the command for ``meas`` at the references ``refs``, then advance by dt."""
    if g.law == LAW_PID:  # the cascaded PID baseline (autopilot.pid) shares only the actuator path
        pid.step(meas, refs, g, state, dt, initialise, out)
        _actuate(g, out, cmd, work[2 * fls.N_RULES :])
        return
    xi1 = work[: fls.N_RULES]
    xi2 = work[fls.N_RULES : 2 * fls.N_RULES]
    _position_loop(meas, refs, g, state, out, initialise)
    _force_and_attitude(meas, refs, g, state, out, xi1, initialise)
    _attitude_loop(meas, refs, g, state, out, initialise)
    _torque(meas, g, state, out, xi2, initialise)
    _actuate(g, out, cmd, work[2 * fls.N_RULES :])
    if dt > 0.0:
        _advance(meas, g, state, out, cmd, xi1, xi2, dt)


@njit
def new_buffers():
    """(state, cmd, out, work) arrays for one controller instance."""
    return np.zeros(STATE_SIZE), np.zeros(4), np.zeros(OUT_SIZE), np.zeros(WORK_SIZE)


class Controller:
    """Convenience holder: ``step(meas, refs, dt) -> cmd``; the first call initialises (M3)."""

    def __init__(self, gains):
        self.gains = gains
        self.state, self.cmd, self.out, self.work = new_buffers()
        self.started = False

    def step(self, meas, refs, dt):
        run_step(meas, refs, self.gains, self.state, dt, not self.started, self.cmd, self.out, self.work)
        self.started = True
        return self.cmd
