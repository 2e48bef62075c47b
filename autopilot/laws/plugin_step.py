"""What surrounds a user's controller (:mod:`autopilot.api`) in the loop, compiled: its references, the
actuator path and the log buffer, the same for the plain and the compiled form, in process and in
heli-autopilot (so both give the same run).

- :func:`api_refs`: the loop's references (``refs``, :mod:`helisitl.core.ctrl_layout`) -> the interface's
  (``api.REFS_*``): the same values plus the position SPA of the shipped scheme (``safe_value`` with
  ``spa_h_pos``), the safe reference a law may track.
- :func:`actuate`: limits, then the float32 normalisation of the wire, as the shipped controllers'
  ``_actuate``: ``cmd`` becomes what the plant will apply.
- :func:`fill_out`: the shipped layout's references, bounds and command in ``out`` (the readers of the
  log and the metrics find them where they find the built-ins'); the law's internals are not there.
- :func:`out_of_range`: a raw output that is not finite or beyond float32 (what the wire can carry).
"""

import numpy as np

from helisitl.core.ctrl_layout import (
    O_ALOW,
    O_ATT_C,
    O_ATT_D,
    O_ATT_R,
    O_AUP,
    O_PLOW,
    O_POS_C,
    O_POS_D,
    O_POS_R,
    O_PUP,
    O_THRUST,
    O_TORQUE,
    REF_LOW,
    REF_POS_D,
    REF_PSI_D,
    REF_UP,
)
from helisitl.core.jit import njit
from helisitl.core.wire_state import FLOAT32_MAX, denormalise_command, normalise_command

from ..paper.spa import safe_value

API_REFS_SIZE = 19  # autopilot.api.REFS_SIZE (api is plain Python: its numbers are repeated here)
API_POS_SAFE = 16


@njit
def api_refs(refs, spa_h_pos, into):
    for k in range(16):
        into[k] = refs[k]
    for k in range(3):
        into[API_POS_SAFE + k] = safe_value(refs[REF_POS_D + k], refs[REF_LOW + k], refs[REF_UP + k], spa_h_pos)


@njit
def out_of_range(values):
    for i in range(values.shape[0]):
        if not abs(values[i]) <= FLOAT32_MAX:  # NaN fails the comparison too
            return True
    return False


@njit
def actuate(raw, thrust_max, torque_max, thrust_fs, torque_fs, cmd, controls):
    cmd[0] = min(max(raw[0], 0.0), thrust_max)
    for k in range(3):
        cmd[1 + k] = min(max(raw[1 + k], -torque_max), torque_max)
    normalise_command(cmd, thrust_fs, torque_fs, controls)
    denormalise_command(controls, thrust_fs, torque_fs, cmd)


@njit
def fill_out(refs, api, cmd, out):
    for k in range(3):
        out[O_POS_D + k] = refs[REF_POS_D + k]
        out[O_POS_C + k] = api[API_POS_SAFE + k]
        out[O_POS_R + k] = api[API_POS_SAFE + k]
        out[O_PLOW + k], out[O_PUP + k] = refs[REF_LOW + k], refs[REF_UP + k]
        out[O_ALOW + k], out[O_AUP + k] = refs[REF_LOW + 3 + k], refs[REF_UP + 3 + k]
        out[O_TORQUE + k] = cmd[1 + k]
    out[O_ATT_D + 2] = out[O_ATT_C + 2] = out[O_ATT_R + 2] = refs[REF_PSI_D]
    out[O_THRUST] = cmd[0]


def new_out():
    from helisitl.core.ctrl_layout import OUT_SIZE

    return np.zeros(OUT_SIZE)
