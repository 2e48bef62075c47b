"""What MAVLink carries between simulator and autopilot, as pure compiled functions.

ARCHITECTURE.md (lockstep): for the in-process and the multi-process run to be the same run,
the in-process loop hands the controller and the plant exactly what the wire would carry.
Both modes therefore go through these functions; pymavlink packs floats with the same
IEEE round-to-nearest float32 conversion as ``np.float32``.

State: ODOMETRY (ARCHITECTURE.md, Dependencies) with frame_id LOCAL_NED and child_frame_id BODY_FRD: float32 NED
position, attitude quaternion (w, x, y, z), body-frame velocity, body rates.
Command: HIL_ACTUATOR_CONTROLS controls[0] = T_mr / thrust_fullscale (0..1),
controls[1..3] = Sigma_X,Y,Z / torque_fullscale (-1..1).
"""

import math

import numpy as np

from .jit import njit
from .kinematics import rotation

ODOMETRY_FIELDS = 13  # x, y, z, q0, q1, q2, q3, vx, vy, vz, p, q, r


@njit
def quaternion(phi, theta, psi):
    """ZYX Euler angles -> unit quaternion (w, x, y, z)."""
    cf, sf = math.cos(0.5 * phi), math.sin(0.5 * phi)
    ct, st = math.cos(0.5 * theta), math.sin(0.5 * theta)
    cp, sp = math.cos(0.5 * psi), math.sin(0.5 * psi)
    return (
        cf * ct * cp + sf * st * sp,
        sf * ct * cp - cf * st * sp,
        cf * st * cp + sf * ct * sp,
        cf * ct * sp - sf * st * cp,
    )


@njit
def euler(w, x, y, z):
    """Unit quaternion -> ZYX Euler angles (phi, theta, psi); theta clamped to +-90 deg."""
    s = 2.0 * (w * y - z * x)
    s = min(max(s, -1.0), 1.0)
    return (
        math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y)),
        math.asin(s),
        math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)),
    )


@njit
def state_to_odometry(x, out):
    """Plant state (12) -> the 13 ODOMETRY floats (before float32 rounding)."""
    r = rotation(x[6], x[7], x[8])
    q0, q1, q2, q3 = quaternion(x[6], x[7], x[8])
    out[0], out[1], out[2] = x[0], x[1], x[2]
    out[3], out[4], out[5], out[6] = q0, q1, q2, q3
    # body velocity = R^T v_ned
    out[7] = r[0] * x[3] + r[3] * x[4] + r[6] * x[5]
    out[8] = r[1] * x[3] + r[4] * x[4] + r[7] * x[5]
    out[9] = r[2] * x[3] + r[5] * x[4] + r[8] * x[5]
    out[10], out[11], out[12] = x[9], x[10], x[11]


@njit
def odometry_to_state(f, out):
    """The 13 ODOMETRY floats -> the controller's measurement (12), same layout as the state."""
    phi, theta, psi = euler(f[3], f[4], f[5], f[6])
    r = rotation(phi, theta, psi)
    out[0], out[1], out[2] = f[0], f[1], f[2]
    out[3] = r[0] * f[7] + r[1] * f[8] + r[2] * f[9]
    out[4] = r[3] * f[7] + r[4] * f[8] + r[5] * f[9]
    out[5] = r[6] * f[7] + r[7] * f[8] + r[8] * f[9]
    out[6], out[7], out[8] = phi, theta, psi
    out[9], out[10], out[11] = f[10], f[11], f[12]


@njit
def odometry_rows_to_state(rows, out):
    """:func:`odometry_to_state` of every row (a log's ODOMETRY channel)."""
    for i in range(rows.shape[0]):
        odometry_to_state(rows[i], out[i])


@njit
def round_float32(values):
    """In place: every value rounded to the nearest float32, as the wire does."""
    for i in range(values.shape[0]):
        values[i] = np.float32(values[i])


@njit
def measure(x, fields, out):
    """The whole wire path of the state: plant state -> ODOMETRY -> float32 -> measurement."""
    state_to_odometry(x, fields)
    round_float32(fields)
    odometry_to_state(fields, out)


@njit
def normalise_command(cmd, thrust_fs, torque_fs, out):
    """Command (N, N m) -> the four normalised float32 controls of HIL_ACTUATOR_CONTROLS."""
    out[0] = np.float32(cmd[0] / thrust_fs)
    for i in range(1, 4):
        out[i] = np.float32(cmd[i] / torque_fs)


@njit
def denormalise_command(controls, thrust_fs, torque_fs, out):
    """The four normalised controls -> command (N, N m), as the plant applies it."""
    out[0] = controls[0] * thrust_fs
    for i in range(1, 4):
        out[i] = controls[i] * torque_fs


FLOAT32_MAX = float(
    np.finfo(np.float32).max
)  # what a MAVLink float carries (protocol.constants, which a core cannot import)


@njit
def fits_float32(values):
    """True when every value is finite and within float32's range (what a MAVLink float can carry)."""
    for i in range(values.shape[0]):
        if not abs(values[i]) <= FLOAT32_MAX:  # NaN fails the comparison too
            return False
    return True
