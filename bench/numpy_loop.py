"""The closed loop in plain NumPy: the baseline the compiled core is measured against.

The same equations as helisitl.run.inprocess.closed_loop (plant, float32 wire, references,
SPA -> DSC -> command filters -> fixed-time laws with FLS and HODO), written the way one
would in NumPy without a compiler: a small array per quantity per step, vector operations
over the three axes, with the departures R1-R4 (docs/ERRATA.md; R5 is refused).
``tests/test_montecarlo.py`` holds its trajectory to the compiled one within the loop's
floating-point sensitivity; ``bench/bench_core.py`` times both.

    .venv/bin/python bench/numpy_loop.py [--duration 2]
"""

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from autopilot.paper.fixed_time import YOUNG_H  # noqa: E402
from helisitl.run import inprocess, scenario  # noqa: E402


def signals(table, t):
    """c + sum a sin(w t + p) for every row (unused terms have a = 0)."""
    a, w, p = table[:, 2::3], table[:, 3::3], table[:, 4::3]
    n = table[:, 1:2]
    used = np.arange(a.shape[1])[None, :] < n
    return table[:, 0] + np.sum(np.where(used, a * np.sin(w * t + p), 0.0), axis=1)


def rotation(om):
    cf, ct, cp = np.cos(om)
    sf, st, sp = np.sin(om)
    return np.array([[ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp],
                     [ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp],
                     [-st, sf * ct, cf * ct]])  # fmt: skip


def h_matrix(om):
    cf, sf = np.cos(om[0]), np.sin(om[0])
    ct, tt = np.cos(om[1]), np.tan(om[1])
    return np.array([[1.0, sf * tt, cf * tt], [0.0, cf, -sf], [0.0, sf / ct, cf / ct]])


def gyroscopic(j, mu):
    return np.cross(mu, j * mu) / j


def measure(x):
    """state -> ODOMETRY (quaternion, body velocity) -> float32 -> measured state."""
    r = rotation(x[6:9])
    half = 0.5 * x[6:9]
    (cf, ct, cp), (sf, st, sp) = np.cos(half), np.sin(half)
    q = np.array([cf * ct * cp + sf * st * sp, sf * ct * cp - cf * st * sp, cf * st * cp + sf * ct * sp,
                  cf * ct * sp - sf * st * cp])  # fmt: skip
    f = np.concatenate((x[0:3], q, r.T @ x[3:6], x[9:12])).astype(np.float32).astype(np.float64)
    w, qx, qy, qz = f[3:7]
    s = np.clip(2.0 * (w * qy - qz * qx), -1.0, 1.0)
    om = np.array([np.arctan2(2.0 * (w * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy)), np.arcsin(s),
                   np.arctan2(2.0 * (w * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))])  # fmt: skip
    return np.concatenate((f[0:3], rotation(om) @ f[7:10], om, f[10:13]))


def sig(e, a):
    return np.sign(e) * np.abs(e) ** a


def sig_layer(e, a, eps):
    """R1: sig^a(e) outside |e| < eps, its chord eps^(a-1) e inside (eps = 0: sig^a)."""
    return np.where(np.abs(e) < eps, (eps if eps > 0.0 else 1.0) ** (a - 1.0) * e, sig(e, a))


def tau(e, h1, h2, g, eps=0.0):
    return -h1 * sig_layer(e, 4.0 * g.j_exp - 3.0, eps) - h2 * sig(e, 4.0 * g.l_exp - 3.0)


def basis(h, centres, width):
    acc = -np.sum((h[None, :] - centres[:, None]) ** 2, axis=1) / (width * width)
    e = np.exp(acc - acc.max())
    return e / e.sum()


class Controller:
    """The controller of autopilot.laws.controller with NumPy 3-vectors; attribute names follow the paper."""

    def __init__(self, g):
        self.g = g
        z3 = np.zeros(3)
        self.dsc_p, self.dsc_pr, self.dsc_a, self.dsc_ar = z3.copy(), z3.copy(), z3.copy(), z3.copy()
        self.cf = [[z3.copy(), z3.copy()] for _ in range(4)]  # (delta, eta) of filters (26)-(29)
        self.rho = [z3.copy() for _ in range(4)]
        self.w1, self.w2 = np.zeros((11, 3)), np.zeros((11, 3))
        r = g.hodo_order
        powers = np.arange(1, r + 1)  # per-axis gains k_s c_i^(s+1) (hodo_bw1, hodo_bw2: autopilot.paper.hodo.gain)
        self.k1 = np.asarray(g.hodo_k1[:r])[None, :] * np.asarray(g.hodo_bw1)[:, None] ** powers[None, :]
        self.k2 = np.asarray(g.hodo_k2[:r])[None, :] * np.asarray(g.hodo_bw2)[:, None] ** powers[None, :]
        self.eta1, self.eta2 = np.zeros((3, r)), np.zeros((3, r))
        self.d1f, self.d2f = z3.copy(), z3.copy()  # R2 output filters of the observers
        if g.force_filter or g.e2_filter:
            raise ValueError("numpy_loop: the R5 filters (force_filter, e2_filter) are not rendered here")

    def step(self, meas, refs, dt, init):
        g = self.g
        p, v, om, mu = meas[0:3], meas[3:6], meas[6:9], meas[9:12]
        low, up = refs[4:10], refs[10:16]
        # position: SPA, DSC, CF(26), alpha1 (44), CF(27)
        eps = g.spa_h_pos * (up[0:3] - low[0:3])
        pos_c = np.minimum(np.maximum(refs[0:3], low[0:3] + eps), up[0:3] - eps) if g.use_spa else refs[0:3]
        if init:
            self.dsc_p, self.dsc_pr = pos_c.copy(), np.zeros(3)
            self.cf[0] = [self.dsc_p.copy(), np.zeros(3)]
        pos_r = self.dsc_p.copy()
        e1 = p - self.cf[0][0] - self.rho[0]
        alpha1 = tau(e1, g.h11, g.h12, g, g.sig_layer1) + g.gamma1 * self.cf[0][1] - 0.75 * e1 - g.k_rho1 * self.rho[0]
        if init:
            self.cf[1] = [alpha1.copy(), np.zeros(3)]
        e2 = v - self.cf[1][0] - self.rho[1]
        # force (57) with FLS_1 and HODO_1, extraction (60)
        gv = np.array([g.gv[0] * p[1] * om[2], g.gv[1] * np.cos(g.gv[2] * om[2]), g.gv[3] * np.sin(g.gv[4] * p[2])])
        ito = g.ito_coef * np.sum(gv * gv) ** 2
        xi1 = basis(meas[0:6], np.asarray(g.fls_centres1), g.fls_width1) if g.use_fls else np.zeros(11)
        if init and g.use_hodo:
            self.eta1 = -self.k1 * v[:, None]
        phi1 = self.w1.T @ xi1 / g.lambda1 if g.use_fls else np.zeros(3)
        d1 = self.eta1[:, 0] + self.k1[:, 0] * v if g.use_hodo else np.zeros(3)
        d1_used = self.d1f if g.use_hodo and g.hodo_filter1 > 0.0 else d1  # R2
        e2c = e2**3
        force = g.mass * (tau(e2, g.h21, g.h22, g, g.sig_layer2) + g.gamma2 * self.cf[1][1] - g.k_rho2 * self.rho[1]
                          - 0.25 * e2 - np.array([0.0, 0.0, g.g]) - phi1 - d1_used - 0.5 * e2c
                          - 0.5 * e2c / (g.lambda1 * g.lambda1) - ito * e2)  # fmt: skip
        s13 = min(force[2], -g.vertical_floor * g.mass * g.g)
        cp, sp = np.cos(om[2]), np.sin(om[2])
        theta_d = np.arctan2(-(force[0] * cp + force[1] * sp), -s13)
        phi_d = np.arctan(np.cos(theta_d) * (force[0] * sp - force[1] * cp) / s13)
        thrust = -s13 / (np.cos(om[0]) * np.cos(om[1]))
        att_d = np.array([phi_d, theta_d, refs[3]])
        # attitude: SPA, DSC, CF(28), alpha2 (66), mu_c, CF(29)
        hm = h_matrix(om)
        eps = np.maximum(g.spa_h_att * (up[3:6] - low[3:6]), g.spa_min_att_deg * np.pi / 180.0)  # R4
        att_c = np.minimum(np.maximum(att_d, low[3:6] + eps), up[3:6] - eps) if g.use_spa_attitude else att_d
        if init:
            self.dsc_a, self.dsc_ar = att_c.copy(), np.zeros(3)
            self.cf[2] = [self.dsc_a.copy(), np.zeros(3)]
        att_r = self.dsc_a.copy()
        e3 = om - self.cf[2][0] - self.rho[2]
        rows = np.sum(np.abs(hm) ** (4.0 / 3.0), axis=1)
        alpha2 = (
            tau(e3, g.h31, g.h32, g, g.sig_layer3)
            + g.gamma3 * self.cf[2][1]
            - g.k_rho3 * self.rho[2]
            - YOUNG_H * rows * e3
        )
        st, ct = np.sin(om[1]), np.cos(om[1])
        sf, cf = np.sin(om[0]), np.cos(om[0])
        mu_c = np.array([alpha2[0] - st * alpha2[2], cf * alpha2[1] + sf * ct * alpha2[2],
                         -sf * alpha2[1] + cf * ct * alpha2[2]])  # fmt: skip
        if init:
            self.cf[3] = [mu_c.copy(), np.zeros(3)]
        e4 = mu - self.cf[3][0] - self.rho[3]
        # torque (79) with FLS_2, HODO_2
        j = np.array([g.jx, g.jy, g.jz])
        gm = np.array([g.gmu[0] * v[0] * v[2], 0.0, g.gmu[1] * np.sin(g.gmu[2] * v[2])])
        ito2 = g.ito_coef * np.sum(gm * gm) ** 2
        gyro = gyroscopic(j, mu)
        xi2 = basis(meas[6:12], np.asarray(g.fls_centres2), g.fls_width2) if g.use_fls else np.zeros(11)
        if init and g.use_hodo:
            self.eta2 = -self.k2 * mu[:, None]
        phi2 = self.w2.T @ xi2 / g.lambda2 if g.use_fls else np.zeros(3)
        d2 = self.eta2[:, 0] + self.k2[:, 0] * mu if g.use_hodo else np.zeros(3)
        d2_used = self.d2f if g.use_hodo and g.hodo_filter2 > 0.0 else d2  # R2
        e4c = e4**3
        torque = j * (tau(e4, g.h41, g.h42, g, g.sig_layer4) + g.gamma4 * self.cf[3][1] - g.k_rho4 * self.rho[3] + gyro
                      - 0.25 * e4 - phi2 - d2_used - 0.5 * e4c - 0.5 * e4c / (g.lambda2 * g.lambda2)
                      - ito2 * e4)  # fmt: skip
        # limits and the float32 normalisation of the wire
        cmd = np.concatenate(([min(max(thrust, 0.0), g.thrust_max)], np.clip(torque, -g.torque_max, g.torque_max)))
        fs = np.array([g.thrust_fullscale, g.torque_fullscale, g.torque_fullscale, g.torque_fullscale])
        cmd = (cmd / fs).astype(np.float32).astype(np.float64) * fs
        if dt > 0.0:
            self.advance(meas, cmd, pos_c, pos_r, alpha1, att_c, att_r, mu_c, e2c, e4c, xi1, xi2, phi1, phi2, hm, dt)
        return cmd

    def advance(self, meas, cmd, pos_c, pos_r, alpha1, att_c, att_r, mu_c, e2c, e4c, xi1, xi2, phi1, phi2, hm, dt):
        g = self.g
        v, om, mu = meas[3:6], meas[6:9], meas[9:12]
        j = np.array([g.jx, g.jy, g.jz])
        b = rotation(om)[:, 2]
        drift1 = -cmd[0] / g.mass * b + np.array([0.0, 0.0, g.g])
        drift2 = -gyroscopic(j, mu) + cmd[1:4] / j
        hv = hm @ (self.rho[3] + self.cf[3][0] - mu_c)
        err = self.dsc_p - pos_c
        self.dsc_p, self.dsc_pr = self.dsc_p + (self.dsc_pr - g.dsc_pos_sigma1 * err) * dt, \
            self.dsc_pr - g.dsc_pos_sigma2 * err * dt  # fmt: skip
        err = self.dsc_a - att_c
        self.dsc_a, self.dsc_ar = self.dsc_a + (self.dsc_ar - g.dsc_att_sigma1 * err) * dt, \
            self.dsc_ar - g.dsc_att_sigma2 * err * dt  # fmt: skip
        rho1_rate = self.rho[1] + self.cf[1][0] - alpha1 - g.k_rho1 * self.rho[0]
        filters = ((pos_r, g.gamma1, g.nu1, 0.0), (alpha1, g.gamma2, g.nu2, 0.0),
                   (att_r, g.gamma3, g.nu3, g.cf3_rate_max), (mu_c, g.gamma4, g.nu4, g.cf4_rate_max))  # fmt: skip
        for i, (cmd_in, gamma, nu, rate_max) in enumerate(filters):
            delta, eta = self.cf[i]
            eta_new = eta + (-2.0 * nu * gamma * eta - gamma * (delta - cmd_in)) * dt
            if rate_max > 0.0:  # R3: |Gamma eta| <= rate_max
                eta_new = np.clip(eta_new, -rate_max / gamma, rate_max / gamma)
            self.cf[i] = [delta + gamma * eta * dt, eta_new]
        self.rho[0] = self.rho[0] + rho1_rate * dt
        self.rho[1] = self.rho[1] - g.k_rho2 * self.rho[1] * dt
        self.rho[2] = self.rho[2] + (hv - g.k_rho3 * self.rho[2]) * dt
        self.rho[3] = self.rho[3] - g.k_rho4 * self.rho[3] * dt
        if g.use_hodo:  # R2 output filters first, from the observers' state before their step
            for w_f, name, eta, k, x in ((g.hodo_filter1, "d1f", self.eta1, self.k1, v),
                                         (g.hodo_filter2, "d2f", self.eta2, self.k2, mu)):  # fmt: skip
                if w_f > 0.0:
                    d_hat, d_rate = eta[:, 0] + k[:, 0] * x, eta[:, 1] + k[:, 1] * x
                    d_f = getattr(self, name)
                    setattr(self, name, d_f + (w_f * (d_hat - d_f) + d_rate * g.hodo_filter_ff) * dt)
            self.eta1 = hodo_advance(self.eta1, self.k1, v, drift1, phi1, dt)
            self.eta2 = hodo_advance(self.eta2, self.k2, mu, drift2, phi2, dt)
        if g.use_fls:
            self.w1 = self.w1 + dt * (g.fls_gamma1 * np.outer(xi1, e2c) / g.lambda1 - g.fls_xi1 * self.w1)
            self.w2 = self.w2 + dt * (g.fls_gamma2 * np.outer(xi2, e4c) / g.lambda2 - g.fls_xi2 * self.w2)


def hodo_advance(eta, k, x, drift, phi_hat, dt):
    innovation = drift + eta[:, 0] + k[:, 0] * x + phi_hat
    d = -k * innovation[:, None]
    d[:, :-1] += eta[:, 1:] + k[:, 1:] * x[:, None]
    return eta + d * dt


def plant_step(x, cmd, t, dt, dw, p):
    thrust = min(max(cmd[0], 0.0), p.thrust_max)
    torque = np.clip(cmd[1:4], -p.torque_max, p.torque_max)
    om, mu = x[6:9], x[9:12]
    j = np.array([p.jx, p.jy, p.jz])
    d1, d2 = signals(p.d1, t), signals(p.d2, t)
    gv = np.array([p.gv[0] * x[1] * x[8], p.gv[1] * np.cos(p.gv[2] * x[8]), p.gv[3] * np.sin(p.gv[4] * x[2])])
    gm = np.array([p.gmu[0] * x[3] * x[5], 0.0, p.gmu[1] * np.sin(p.gmu[2] * x[5])])
    acc = -thrust / p.mass * rotation(om)[:, 2] + np.array([0.0, 0.0, p.g]) + d1
    sq = np.sqrt(dt)
    return np.concatenate((x[0:3] + x[3:6] * dt, x[3:6] + acc * dt + gv * sq * dw[0:3],
                           om + (h_matrix(om) @ mu) * dt,
                           mu + (-gyroscopic(j, mu) + torque / j + d2) * dt + gm * sq * dw[3:6]))  # fmt: skip


def run(sc, duration, seed=None):
    """(frames, 12) measured states of the NumPy closed loop, as inprocess.run's ``meas`` (float64):
    the controller at the plant steps k % N == 0 with dt = N plant dt, its command held for N steps."""
    n = int(round(duration / sc.dt))
    every = sc.control_every
    draws = inprocess.noise(sc.seed if seed is None else seed, n)
    table = sc.reference_table()
    ctrl = Controller(sc.gains)
    x = sc.x0.copy()
    out = np.empty((-(-n // every), 12))
    ctrl_dt = sc.control_dt_us * 1e-6
    for k in range(n):
        t = (k * sc.dt_us) * 1e-6
        if k % every == 0:
            meas = measure(x)
            out[k // every] = meas
            cmd = ctrl.step(meas, signals(table, t), ctrl_dt, k == 0)
        x = plant_step(x, cmd, t, sc.dt, draws[k], sc.plant)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=2.0)
    a = ap.parse_args()
    sc = scenario.load("paper")
    t0 = time.process_time()
    run(sc, a.duration)
    cpu = time.process_time() - t0
    print(f"plain NumPy closed loop: {a.duration / sc.dt / cpu:,.0f} steps/s (CPU time, {a.duration:g} s simulated)")


if __name__ == "__main__":
    main()
