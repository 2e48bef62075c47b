"""LQR on the hover linearisation, tracking the SPA's safe position reference.

About hover (T = m g, small angles, NED) the translational dynamics are three double integrators,
x'' = a_x, y'' = a_y, z'' = a_z, and each attitude angle is one too, J phi'' = tau. For x'' = u with
cost integral of q_p e^2 + q_v e'^2 + r u^2 the Riccati equation has the closed-form solution
u = -(k_p e + k_v e'), k_p = sqrt(q_p / r), k_v = sqrt(q_v / r + 2 k_p). The outer loop's accelerations
give the desired force Sigma = m (a - G); its direction gives the desired roll and pitch (the yaw is
the reference's) and the thrust, and the inner loop's LQR the torques.
"""

import math

from numba import njit

from autopilot import api

PARAMETERS = {
    "q_pos": api.Parameter(4.0, 1e-3, 1e3, "weight of the position error"),
    "q_vel": api.Parameter(4.0, 0.0, 1e3, "weight of the velocity"),
    "r_acc": api.Parameter(1.0, 1e-3, 1e3, "weight of the commanded acceleration"),
    "q_att": api.Parameter(1e5, 1e-2, 1e7, "weight of the attitude error"),
    "q_rate": api.Parameter(400.0, 0.0, 1e6, "weight of the body rates"),
    "max_tilt": api.Parameter(0.3, 0.05, 1.0, "rad: the largest roll or pitch it asks for"),
}
SIGNALS = ("e_x", "e_y", "e_z", "phi_d", "theta_d")


@njit
def _lqr_gains(q, qd, r):
    kp = math.sqrt(q / r)
    return kp, math.sqrt(qd / r + 2.0 * kp)


@njit(cache=True)
def step(t, dt, meas, refs, vehicle, params, state, initialise, cmd, signals):
    mass, jx, jy, jz, g = vehicle[0], vehicle[1], vehicle[2], vehicle[3], vehicle[4]
    kp, kv = _lqr_gains(params[0], params[1], params[2])
    ka, kr = _lqr_gains(params[3], params[4], 1.0)
    tilt = params[5]
    acc = [0.0, 0.0, 0.0]
    for k in range(3):
        e = meas[k] - refs[16 + k]  # api.REFS_POS_SAFE
        acc[k] = -(kp * e + kv * meas[3 + k])
        signals[k] = e
    s1, s2, s3 = mass * acc[0], mass * acc[1], mass * (acc[2] - g)
    s3 = min(s3, -0.1 * mass * g)
    psi = refs[3]
    cp, sp = math.cos(psi), math.sin(psi)
    theta_d = min(max(math.atan2(-(s1 * cp + s2 * sp), -s3), -tilt), tilt)
    phi_d = min(max(math.atan(math.cos(theta_d) * (s1 * sp - s2 * cp) / s3), -tilt), tilt)
    cmd[0] = -s3 / (math.cos(meas[6]) * math.cos(meas[7]))
    desired = (phi_d, theta_d, psi)
    inertia = (jx, jy, jz)
    for k in range(3):
        e = meas[6 + k] - desired[k]
        if k == 2:
            e = math.atan2(math.sin(e), math.cos(e))
        cmd[1 + k] = -inertia[k] * (ka * e + kr * meas[9 + k])
    signals[3], signals[4] = phi_d, theta_d


class LQR(api.Controller):
    """The plain-Python form: the same law, called once per frame."""

    label = "LQR (hover)"
    parameters = PARAMETERS
    signals = SIGNALS

    def reset(self):
        import numpy as np

        self._vehicle = self.vehicle.as_array()
        self._cmd, self._signals, self._state = np.zeros(4), np.zeros(len(SIGNALS)), np.zeros(0)

    def step(self, frame):
        import numpy as np

        params = np.array([self.params[name] for name in PARAMETERS])
        step.py_func(frame.t, frame.dt, frame.meas, frame.refs, self._vehicle, params, self._state,
                     frame.initialise, self._cmd, self._signals)  # fmt: skip
        for name, value in zip(SIGNALS, self._signals, strict=True):
            self.publish(name, value)
        return self._cmd.copy()


LQR_COMPILED = api.CompiledController(step, PARAMETERS, state_size=0, signals=SIGNALS, label="LQR (hover, compiled)")
