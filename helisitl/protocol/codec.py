"""The wire form of what both sides exchange, encoded and decoded in one place.

The per-step messages carry the bit-for-bit contract between the in-process and the
multi-process runs, so heli-sim, heli-autopilot and the in-process log writer
(:mod:`helisitl.logs.logwrite`) all build them here:

- ODOMETRY (heli-sim): the 13 ``wire_state`` fields (position, quaternion, velocity, body rates),
  local NED / body FRD, covariance unknown;
- HIL_ACTUATOR_CONTROLS (heli-autopilot): the normalised command, armed flag, lockstep flag;
- HELI_CTRL_POS / HELI_CTRL_ATT (heli-autopilot): the controller's internals, 14 and 15
  consecutive 3-vectors of its output buffer (the caller slices them out of its layout);
- HELI_SIM_TRUTH (heli-sim): d1, d2, Delta f_V, Delta f_mu.

Signals (:mod:`helisitl.core.signals`) travel in HELI_TRAJECTORY / HELI_BOUNDARY as
``c, n_terms, a[3], w[3], p[3]`` (doubles, so a signal reaches the controller bit for bit).
The functions return message objects; the sender packs them with its own sequence numbers.
"""

from __future__ import annotations

import numpy as np

from helisitl.core.signals import MAX_TERMS, SIGNAL_WIDTH

from . import dialect
from .constants import HIL_LOCKSTEP_FLAG, MAV_FRAME_BODY_FRD, MAV_FRAME_LOCAL_NED, MAV_MODE_FLAG_SAFETY_ARMED

_mav = dialect.load()
NAN_COVARIANCE = [float("nan")] + [0.0] * 20  # ODOMETRY: covariance unknown
CTRL_POS_VECTORS, CTRL_ATT_VECTORS = 14, 15  # 3-vectors in HELI_CTRL_POS (+ thrust) and HELI_CTRL_ATT
ODOMETRY_QUALITY = 100  # percent: the simulator's state is exact


def odometry(t_us: int, f):
    """ODOMETRY of the 13 wire_state fields ``f`` (already rounded to float32)."""
    return _mav.MAVLink_odometry_message(
        t_us, MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_FRD, f[0], f[1], f[2], [f[3], f[4], f[5], f[6]], f[7], f[8], f[9],
        f[10], f[11], f[12], NAN_COVARIANCE, NAN_COVARIANCE, 0, 0, ODOMETRY_QUALITY)  # fmt: skip


def odometry_fields(msg, out) -> None:
    """The 13 wire_state fields of an ODOMETRY message, into ``out``."""
    out[:] = (msg.x, msg.y, msg.z, *msg.q, msg.vx, msg.vy, msg.vz, msg.rollspeed, msg.pitchspeed, msg.yawspeed)


def actuator_controls(t_us: int, controls, armed: bool):
    """HIL_ACTUATOR_CONTROLS answering the state stamped ``t_us`` (16 normalised controls)."""
    return _mav.MAVLink_hil_actuator_controls_message(
        t_us, controls, MAV_MODE_FLAG_SAFETY_ARMED if armed else 0, HIL_LOCKSTEP_FLAG)  # fmt: skip


def command_controls(msg):
    """The four normalised controls (thrust, torques) of a HIL_ACTUATOR_CONTROLS message."""
    return np.asarray(msg.controls[:4], float)


def ctrl_pos(t_us: int, vectors, thrust):
    """HELI_CTRL_POS: ``vectors`` holds CTRL_POS_VECTORS consecutive 3-vectors (42 values)."""
    return _mav.MAVLink_heli_ctrl_pos_message(
        t_us, *(vectors[3 * i : 3 * i + 3] for i in range(CTRL_POS_VECTORS)), thrust)  # fmt: skip


def ctrl_att(t_us: int, vectors):
    """HELI_CTRL_ATT: ``vectors`` holds CTRL_ATT_VECTORS consecutive 3-vectors (45 values)."""
    return _mav.MAVLink_heli_ctrl_att_message(t_us, *(vectors[3 * i : 3 * i + 3] for i in range(CTRL_ATT_VECTORS)))


def sim_truth(t_us: int, truth):
    """HELI_SIM_TRUTH of the 12 truth values (d1, d2, Delta f_V, Delta f_mu)."""
    return _mav.MAVLink_heli_sim_truth_message(t_us, truth[0:3], truth[3:6], truth[6:9], truth[9:12])


def row_from_fields(c, n_terms, a, w, p) -> np.ndarray:
    row = np.zeros(SIGNAL_WIDTH)
    row[0], row[1] = c, n_terms
    for i in range(min(int(n_terms), MAX_TERMS)):
        row[2 + 3 * i : 5 + 3 * i] = (a[i], w[i], p[i])
    return row


def fields_from_row(row) -> tuple:
    n = int(row[1])
    a, w, p = [0.0] * 3, [0.0] * 3, [0.0] * 3
    for i in range(n):
        a[i], w[i], p[i] = row[2 + 3 * i : 5 + 3 * i]
    return float(row[0]), n, a, w, p
