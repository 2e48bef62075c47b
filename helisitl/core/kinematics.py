"""Rigid-body kinematics shared by the plant and the controller (ERRATA M1).

NED world frame, FRD body frame, ZYX Euler angles Omega = (phi, theta, psi):
R = Rz(psi) Ry(theta) Rx(phi) maps body to NED; dOmega/dt = H(Omega) mu with mu the body rate.
H is singular at |theta| = 90 deg. All functions are scalar and compiled.
"""

import math

from .jit import njit


@njit
def rotation(phi, theta, psi):
    """R = Rz Ry Rx (body -> NED) as a 9-tuple, row major."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return (
        ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp,
        ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp,
        -st, sf * ct, cf * ct,
    )  # fmt: skip


@njit
def thrust_direction(phi, theta, psi):
    """Third column of R: the NED direction of body +z (thrust acts along -it)."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return (cf * st * cp + sf * sp, cf * st * sp - sf * cp, cf * ct)


@njit
def euler_rates(phi, theta, p, q, r):
    """H(Omega) mu: Euler-angle rates from body rates (M1)."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, tt = math.cos(theta), math.tan(theta)
    return (
        p + sf * tt * q + cf * tt * r,
        cf * q - sf * r,
        (sf * q + cf * r) / ct,
    )


@njit
def h_matrix(phi, theta):
    """H(Omega) as a 9-tuple, row major (M1)."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, tt = math.cos(theta), math.tan(theta)
    return (1.0, sf * tt, cf * tt, 0.0, cf, -sf, 0.0, sf / ct, cf / ct)


@njit
def body_rates(phi, theta, a, b, c):
    """H(Omega)^-1 applied to Euler rates (a, b, c) (M1, E11)."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    return (a - st * c, cf * b + sf * ct * c, -sf * b + cf * ct * c)


@njit
def gyroscopic(jx, jy, jz, p, q, r):
    """J^-1 (mu x J mu) for a diagonal inertia J (E3)."""
    return ((q * jz * r - r * jy * q) / jx, (r * jx * p - p * jz * r) / jy, (p * jy * q - q * jx * p) / jz)
