"""Safety protection algorithm, Section 3.1 (E8).

Cases I-III written compactly: the desired value is clamped into the boundary shrunk by the
time-varying margin eps = h (up - low), h in (0, 0.5). Only the value is produced; the DSC
(14) rebuilds the derivatives (E8). h is not given in the paper: 0.1 for positions and 0.05
for angles worked (E8, E26).

Departure R4 (README): for the angles the margin is max(h (up - low), eps_min). With h = 0.05 the
relative margin is only about 0.9 deg where the lower roll bound rises to -6 deg (E27), which leaves
no room for the attitude error; an absolute floor keeps the commanded angle eps_min from a bound.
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


@njit
def safe_value_min_margin(desired, low, up, h, eps_min):
    """:func:`safe_value` with the margin at least ``eps_min`` (R4: an absolute angle margin)."""
    eps = max(h * (up - low), eps_min)
    return min(max(desired, low + eps), up - eps)
