"""Safety protection algorithm, Section 3.1 (E8).

Cases I-III written compactly: the desired value is clamped into the boundary shrunk by the
time-varying margin eps = h (up - low), h in (0, 0.5). Only the value is produced; the DSC
(14) rebuilds the derivatives (E8). h is not given in the paper: 0.1 for positions and 0.05
for angles worked (E8, E26).
"""

from helisitl.core.jit import njit


@njit
def margin(low, up, h):
    """eps = h (up - low)."""
    return h * (up - low)


@njit
def safe_value(desired, low, up, h):
    """zeta_c = min(max(zeta_d, low + eps), up - eps): the desired safety signal."""
    eps = h * (up - low)
    return min(max(desired, low + eps), up - eps)
