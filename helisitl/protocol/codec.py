"""The wire form of what both sides exchange, encoded and decoded in one place.

The per-step messages carry the bit-for-bit contract between the in-process and the
multi-process runs, so heli-sim, heli-autopilot and the in-process log writer
(:mod:`helisitl.logs.logwrite`) all build them here:

- ODOMETRY (heli-sim): the 13 ``wire_state`` fields (position, quaternion, velocity, body rates),
  local NED / body FRD, covariance unknown;
- HIL_ACTUATOR_CONTROLS (heli-autopilot): the normalised command, armed flag, lockstep flag;
- HELI_CTRL_POS / HELI_CTRL_ATT (heli-autopilot): the controller's internals, 14 and 15
  consecutive 3-vectors of its output buffer (the caller slices them out of its layout);
- HELI_SIM_TRUTH (heli-sim): d1, d2, Delta f_V, Delta f_mu;
- HELI_CTRL_USER (heli-autopilot): a user's controller's named signals (:mod:`autopilot.api`), all of one
  frame in one message, their names with them (:func:`ctrl_user_names`, :func:`ctrl_user_signals`).

Each per-step message has one definition here: its payload values in wire order (the dialect's
``ordered_fieldnames``, arrays flattened; ``*_values``), which the processes pack with the
precompiled :class:`~helisitl.protocol.frames.FastPacker` (no message object on the hot path) and
from which the message objects below are built (for the log writer and the general encoder):
one layout, byte for byte the same frames either way.

Signals (:mod:`helisitl.core.signals`) travel in HELI_TRAJECTORY / HELI_BOUNDARY as
``c, n_terms, a[3], w[3], p[3]`` (doubles, so a signal reaches the controller bit for bit).
The message functions return message objects; the sender packs them with its own sequence numbers.
"""

from __future__ import annotations

import numpy as np

from helisitl.core.signals import MAX_TERMS, SIGNAL_WIDTH

from . import dialect
from .constants import HIL_LOCKSTEP_FLAG, MAV_FRAME_BODY_FRD, MAV_FRAME_LOCAL_NED, MAV_MODE_FLAG_SAFETY_ARMED

_mav = dialect.load()
NAN_COVARIANCE = [float("nan")] + [0.0] * 20  # ODOMETRY: covariance unknown
CTRL_POS_VECTORS, CTRL_ATT_VECTORS = 14, 15  # 3-vectors in HELI_CTRL_POS (+ thrust) and HELI_CTRL_ATT
CTRL_USER_VALUES = _mav.MAVLink_heli_ctrl_user_message.array_lengths[1]  # signals in one HELI_CTRL_USER
CTRL_USER_NAMES = _mav.MAVLink_heli_ctrl_user_message.array_lengths[3]  # characters of its comma-separated names
ODOMETRY_QUALITY = 100  # percent: the simulator's state is exact


def _floats(values) -> list:
    return values.tolist() if isinstance(values, np.ndarray) else list(values)


def _message(cls, values):
    """A message object of ``cls`` from its payload values in wire order (arrays flattened)."""
    fields, i = {}, 0
    for name, length in zip(cls.ordered_fieldnames, cls.array_lengths, strict=True):
        if length:
            fields[name], i = list(values[i : i + length]), i + length
        else:
            fields[name], i = values[i], i + 1
    if i != len(values):
        raise ValueError(f"{cls.msgname}: {len(values)} values for {i} wire values")
    return cls(**fields)


# -- ODOMETRY (heli-sim) -------------------------------------------------------------------------------
def odometry_values(t_us: int, f) -> tuple:
    """ODOMETRY of the 13 wire_state fields ``f`` (already rounded to float32), in wire order:
    time_usec, x y z, q, velocity, rates, covariances, frame ids, reset counter, estimator, quality."""
    return (t_us, *_floats(f), *NAN_COVARIANCE, *NAN_COVARIANCE, MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_FRD, 0, 0,
            ODOMETRY_QUALITY)  # fmt: skip


def odometry(t_us: int, f):
    """ODOMETRY of the 13 wire_state fields ``f`` (already rounded to float32)."""
    return _message(_mav.MAVLink_odometry_message, odometry_values(t_us, f))


ODOMETRY_STAMP, ODOMETRY_STATE = 0, slice(1, 14)  # of the wire-order values: time_usec, the 13 fields


def odometry_fields(msg, out) -> None:
    """The 13 wire_state fields of an ODOMETRY message, into ``out``."""
    out[:] = (msg.x, msg.y, msg.z, *msg.q, msg.vx, msg.vy, msg.vz, msg.rollspeed, msg.pitchspeed, msg.yawspeed)


# -- HIL_ACTUATOR_CONTROLS (heli-autopilot) ------------------------------------------------------------
def actuator_controls_values(t_us: int, controls, armed: bool) -> tuple:
    """HIL_ACTUATOR_CONTROLS answering the state stamped ``t_us`` (16 normalised controls), in wire
    order: time_usec, flags, controls[16], mode."""
    return (t_us, HIL_LOCKSTEP_FLAG, *_floats(controls), MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)


def actuator_controls(t_us: int, controls, armed: bool):
    """HIL_ACTUATOR_CONTROLS answering the state stamped ``t_us`` (16 normalised controls)."""
    return _message(_mav.MAVLink_hil_actuator_controls_message, actuator_controls_values(t_us, controls, armed))


COMMAND_STAMP, COMMAND_CONTROLS = 0, slice(2, 6)  # of the wire-order values: time_usec, thrust and torques


def command_controls(msg):
    """The four normalised controls (thrust, torques) of a HIL_ACTUATOR_CONTROLS message."""
    return np.asarray(msg.controls[:4], float)


# -- HELI_CTRL_POS / HELI_CTRL_ATT (heli-autopilot) ------------------------------------------------------
def ctrl_pos_values(t_us: int, vectors, thrust) -> tuple:
    """HELI_CTRL_POS in wire order: ``vectors`` holds CTRL_POS_VECTORS consecutive 3-vectors (42
    values), then the thrust."""
    return (t_us, *_floats(vectors[: 3 * CTRL_POS_VECTORS]), float(thrust))


def ctrl_pos(t_us: int, vectors, thrust):
    """HELI_CTRL_POS: ``vectors`` holds CTRL_POS_VECTORS consecutive 3-vectors (42 values)."""
    return _message(_mav.MAVLink_heli_ctrl_pos_message, ctrl_pos_values(t_us, vectors, thrust))


def ctrl_att_values(t_us: int, vectors) -> tuple:
    """HELI_CTRL_ATT in wire order: ``vectors`` holds CTRL_ATT_VECTORS consecutive 3-vectors (45 values)."""
    return (t_us, *_floats(vectors[: 3 * CTRL_ATT_VECTORS]))


def ctrl_att(t_us: int, vectors):
    """HELI_CTRL_ATT: ``vectors`` holds CTRL_ATT_VECTORS consecutive 3-vectors (45 values)."""
    return _message(_mav.MAVLink_heli_ctrl_att_message, ctrl_att_values(t_us, vectors))


# -- HELI_CTRL_USER (heli-autopilot) -------------------------------------------------------------------
def ctrl_user_names(names) -> bytes:
    """The ``names`` field of HELI_CTRL_USER for signals ``names``; ValueError when they do not fit it."""
    text = ",".join(names)
    if len(names) > CTRL_USER_VALUES or len(text) > CTRL_USER_NAMES or not text.isascii() or any(
            not n or "," in n for n in names):  # fmt: skip
        raise ValueError(f"HELI_CTRL_USER carries at most {CTRL_USER_VALUES} non-empty ASCII names without "
                         f"commas, {CTRL_USER_NAMES} characters in all: {list(names)!r}")  # fmt: skip
    return text.encode()


def ctrl_user_values(t_us: int, values, names: bytes) -> tuple:
    """HELI_CTRL_USER in wire order: ``values`` (one per name of ``names``, from :func:`ctrl_user_names`)."""
    vals = _floats(values)
    return (t_us, *vals, *(0.0,) * (CTRL_USER_VALUES - len(vals)), len(vals), names)


def ctrl_user(t_us: int, values, names: bytes):
    """HELI_CTRL_USER (the char field is one wire value: built by name, not by :func:`_message`)."""
    v = ctrl_user_values(t_us, values, names)
    return _mav.MAVLink_heli_ctrl_user_message(v[0], list(v[1 : 1 + CTRL_USER_VALUES]), v[-2], v[-1])


def ctrl_user_signals(msg) -> dict[str, float]:
    """The signals of a decoded HELI_CTRL_USER by name."""
    names = msg.names.decode() if isinstance(msg.names, bytes) else msg.names
    return dict(zip(names.split(",") if names else (), msg.value[: msg.count], strict=False))


# -- HELI_SIM_TRUTH (heli-sim) ---------------------------------------------------------------------------
def sim_truth_values(t_us: int, truth) -> tuple:
    """HELI_SIM_TRUTH in wire order: the 12 truth values (d1, d2, Delta f_V, Delta f_mu)."""
    return (t_us, *_floats(truth[:12]))


def sim_truth(t_us: int, truth):
    """HELI_SIM_TRUTH of the 12 truth values (d1, d2, Delta f_V, Delta f_mu)."""
    return _message(_mav.MAVLink_heli_sim_truth_message, sim_truth_values(t_us, truth))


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


# -- the per-frame messages into an ArrayPacker's values (helisitl/protocol/array_frames.py) -----------------
# each writes what varies from frame to frame; the rest is set once from the *_values function (``values[:] =``)
def odometry_into(values, t_us: int, f) -> None:
    """ODOMETRY's stamp and 13 wire_state fields ``f`` into ``values`` (set once from :func:`odometry_values`)."""
    values[ODOMETRY_STAMP] = t_us
    values[ODOMETRY_STATE] = f


def actuator_controls_into(values, t_us: int, controls, armed: bool) -> None:
    """HIL_ACTUATOR_CONTROLS (:func:`actuator_controls_values`) into ``values``."""
    values[COMMAND_STAMP] = t_us
    values[1] = HIL_LOCKSTEP_FLAG
    values[2:18] = controls
    values[18] = MAV_MODE_FLAG_SAFETY_ARMED if armed else 0


# -- the messages a loop only logs, as columns of its own row (RowFrames: helisitl/protocol/array_frames.py) ----
# each payload value in wire order: the row's column it is, or -1 for the frame's stamp
def ctrl_pos_index(vectors_at: int, thrust_at: int) -> list[int]:
    """HELI_CTRL_POS (:func:`ctrl_pos_values`) from a row holding CTRL_POS_VECTORS 3-vectors from ``vectors_at``
    and the thrust at ``thrust_at``."""
    return [-1, *range(vectors_at, vectors_at + 3 * CTRL_POS_VECTORS), thrust_at]


def ctrl_att_index(vectors_at: int) -> list[int]:
    """HELI_CTRL_ATT (:func:`ctrl_att_values`) from a row holding CTRL_ATT_VECTORS 3-vectors from ``vectors_at``."""
    return [-1, *range(vectors_at, vectors_at + 3 * CTRL_ATT_VECTORS)]


SIM_TRUTH_INDEX = [-1, *range(12)]  # HELI_SIM_TRUTH (:func:`sim_truth_values`) from the plant's truth row
