"""The metrics series of a recorded run, read back from its MCAP log.

Reads the raw MAVLink channels (``/raw/<s>/<c>/<NAME>``) and builds the same named series as
:func:`helisitl.metrics.series_from_runlog`, from the same float32 values, so the two modes are
scored identically: ODOMETRY (state, through ``wire_state.odometry_to_state``), HELI_CTRL_POS
and HELI_CTRL_ATT (references, bounds, estimates), HELI_SIM_TRUTH (d1, d2, Delta f) and
HIL_ACTUATOR_CONTROLS (times the full-scale values, which the run metadata carries). A state
re-sent by the lockstep simulator appears twice in the log; the first copy counts.
"""

from __future__ import annotations

import numpy as np

from helisitl.dialect.frames import HEADER_V1, HEADER_V2, MAGIC_V2
from helisitl.dialect.jsonform import layout_by_name
from helisitl.wire_state import odometry_to_state

from .recorder import read_log

NAMES = ("ODOMETRY", "HELI_CTRL_POS", "HELI_CTRL_ATT", "HELI_SIM_TRUTH", "HIL_ACTUATOR_CONTROLS")
ODOMETRY_FIELDS = ("x", "y", "z", "q", "vx", "vy", "vz", "rollspeed", "pitchspeed", "yawspeed")


def _columns(name: str, wanted) -> tuple:
    layout = layout_by_name(name)
    fields = {f[0]: f[3] for f in layout.fields}
    index = []
    for w in wanted:
        index.extend(fields[w])
    return layout, index, fields["time_usec"][0]


def read_frames(path, names=NAMES) -> tuple[dict[str, dict[int, tuple]], bool]:
    """{name: {time_usec: struct items}} of the raw frames (first copy per stamp), truncated flag."""
    out = {n: {} for n in names}
    layouts = {n: layout_by_name(n) for n in names}
    time_index = {n: next(f[3][0] for f in layouts[n].fields if f[0] == "time_usec") for n in names}
    reader = read_log(path, topics=lambda t: t.startswith("/raw/") and t.rsplit("/", 1)[-1] in out, order="file")
    for topic, _t, frame in reader:
        name = topic.rsplit("/", 1)[-1]
        header = HEADER_V2 if frame[0] == MAGIC_V2 else HEADER_V1
        items = layouts[name].unpack(frame[header : header + frame[1]])
        out[name].setdefault(items[time_index[name]], items)
    return out, reader.truncated


def _matrix(frames: dict[int, tuple], stamps, layout, names) -> np.ndarray:
    fields = {f[0]: f[3] for f in layout.fields}
    idx = [k for n in names for k in fields[n]]
    return np.array([[frames[s][k] for k in idx] for s in stamps], dtype=np.float64)


def series_from_log(path, thrust_fullscale: float, torque_fullscale: float, dt: float) -> dict:
    frames, truncated = read_frames(path)
    stamps = sorted(set(frames["HELI_CTRL_POS"]) & set(frames["HELI_CTRL_ATT"]) & set(frames["ODOMETRY"])
                    & set(frames["HELI_SIM_TRUTH"]) & set(frames["HIL_ACTUATOR_CONTROLS"]))  # fmt: skip
    odo = _matrix(frames["ODOMETRY"], stamps, layout_by_name("ODOMETRY"), ODOMETRY_FIELDS)
    meas = np.empty((len(stamps), 12))
    for i in range(len(stamps)):
        odometry_to_state(odo[i], meas[i])
    meas = meas.astype(np.float32).astype(np.float64)  # as logged in-process: float32
    pos = _matrix(frames["HELI_CTRL_POS"], stamps, layout_by_name("HELI_CTRL_POS"),
                  ("pos_r", "bound_low", "bound_up", "d1_hat", "fls1"))  # fmt: skip
    att = _matrix(frames["HELI_CTRL_ATT"], stamps, layout_by_name("HELI_CTRL_ATT"),
                  ("att_r", "bound_low", "bound_up", "d2_hat", "fls2"))  # fmt: skip
    truth = _matrix(frames["HELI_SIM_TRUTH"], stamps, layout_by_name("HELI_SIM_TRUTH"), ("d1", "d2", "dfv", "dfmu"))
    ctl = _matrix(frames["HIL_ACTUATOR_CONTROLS"], stamps, layout_by_name("HIL_ACTUATOR_CONTROLS"), ("controls",))
    cmd = np.column_stack((ctl[:, 0] * thrust_fullscale, ctl[:, 1:4] * torque_fullscale)).astype(np.float32)
    t = np.array(stamps, dtype=np.int64) * 1e-6
    return {
        "t": t, "dt": dt, "lost": False, "truncated": truncated,
        "state": np.hstack((meas[:, 0:3], meas[:, 6:9])),
        "ref": np.hstack((pos[:, 0:3], att[:, 0:3])),
        "low": np.hstack((pos[:, 3:6], att[:, 3:6])),
        "up": np.hstack((pos[:, 6:9], att[:, 6:9])),
        "thrust": cmd[:, 0].astype(np.float64), "torque": cmd[:, 1:4].astype(np.float64),
        "d1_hat": pos[:, 9:12], "d2_hat": att[:, 9:12],
        "d1_lumped": truth[:, 0:3] + truth[:, 6:9] - pos[:, 12:15],
        "d2_lumped": truth[:, 3:6] + truth[:, 9:12] - att[:, 12:15],
        "positions": meas[:, 0:3],
    }  # fmt: skip
