"""The metrics series of a recorded run, read back from its MCAP log.

Reads the raw MAVLink channels (``/raw/<s>/<c>/<NAME>``) and builds the same named series as
:func:`helisitl.run.inprocess.series_from_runlog`, from the same float32 values, so the two modes are
scored identically: ODOMETRY (state, through ``wire_state.odometry_to_state``), HELI_CTRL_POS
and HELI_CTRL_ATT (references, bounds, estimates), HELI_SIM_TRUTH (d1, d2, Delta f) and
HIL_ACTUATOR_CONTROLS (times the full-scale values, which the run metadata carries). A state
re-sent by the lockstep simulator appears twice in the log; the first copy counts. Only steps
present in all five channels are kept (a truncated log ends at its last complete chunk).

The channels are read whole with :mod:`helisitl.logs.logread` (numpy, no per-message Python), so
a 180 s log scores in about a second of CPU.
"""

from __future__ import annotations

import math
import re

import numpy as np

from . import logread
from .logread import LogError

LOST_SYSTEM = re.compile(r"; system (\d+)\)")  # how the simulator's "vehicle lost" line names the vehicle
NAMES = ("ODOMETRY", "HELI_CTRL_POS", "HELI_CTRL_ATT", "HELI_SIM_TRUTH", "HIL_ACTUATOR_CONTROLS")
ODOMETRY_FIELDS = ("x", "y", "z", "q", "vx", "vy", "vz", "rollspeed", "pitchspeed", "yawspeed")
POS_FIELDS = ("pos_d", "pos_c", "pos_r", "bound_low", "bound_up", "z1", "z2", "d1_hat", "fls1")
ATT_FIELDS = ("att_d", "att_c", "att_r", "bound_low", "bound_up", "z3", "z4", "d2_hat", "fls2")
# what the metrics use of them (P_d, P_c and z3 for the figures against the SPA output, the path and delta3)
METRIC_POS_FIELDS = ("pos_d", "pos_c", "pos_r", "bound_low", "bound_up", "d1_hat", "fls1")
METRIC_ATT_FIELDS = ("att_r", "bound_low", "bound_up", "z3", "d2_hat", "fls2")
METRIC_ODOMETRY_FIELDS = ("x", "y", "z", "q", "rollspeed", "pitchspeed", "yawspeed")  # no velocities


def read_step_channels(path, names=NAMES, sysid: int | None = None) -> logread.Log:
    """The log with the raw channels of ``names`` decoded (``sysid``: of that vehicle only; None: the first source
    of each); LogError if one of them is absent."""
    raw = logread.raw_topics(*names, sysid=sysid)
    log = logread.read(path, lambda topic: raw(topic) or topic.startswith("/log/"))  # process logs: "lost"
    missing = [n for n in names if log.raw(n) is None]
    if missing:
        whose = "" if sysid is None else f" of system {sysid}"
        raise LogError(f"{path}: no {', '.join(missing)} messages{whose} in this log (a heli-sitl run log has "
                       f"/raw/<sys>/<comp>/<NAME> channels for {', '.join(NAMES)})")  # fmt: skip
    return log


def _first_rows(table: logread.Table) -> tuple[np.ndarray, np.ndarray]:
    """Unique stamps and the row of each one's first copy."""
    return np.unique(table.column("time_usec"), return_index=True)


def aligned_rows(log: logread.Log, names=NAMES) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The stamps (us) present in every channel of ``names``, and per name the rows holding them."""
    columns = {n: log.raw(n).column("time_usec") for n in names}
    first = columns[names[0]]
    if (np.diff(first) > 0).all() and all(np.array_equal(first, c) for c in columns.values()):
        return first, {n: np.arange(len(first)) for n in names}  # the usual run: one copy of every step
    firsts = {n: _first_rows(log.raw(n)) for n in names}
    stamps = firsts[names[0]][0]
    for n in names[1:]:
        stamps = np.intersect1d(stamps, firsts[n][0], assume_unique=True)
    rows = {n: idx[np.searchsorted(uniq, stamps)] for n, (uniq, idx) in firsts.items()}
    return stamps, rows


def _measurements(odometry: np.ndarray) -> np.ndarray:
    """The controller's measurement (12 per row) of every ODOMETRY row: wire_state.odometry_to_state,
    compiled (numba, imported only when the figures need velocities and rates)."""
    from helisitl.core.wire_state import odometry_rows_to_state

    out = np.empty((odometry.shape[0], 12))
    odometry_rows_to_state(odometry, out)
    return out


_atan2 = np.frompyfunc(math.atan2, 2, 1)
_asin = np.frompyfunc(math.asin, 1, 1)


def euler_angles(q: np.ndarray) -> np.ndarray:
    """(phi, theta, psi) of every quaternion row (w, x, y, z): wire_state.euler, the same operations in the
    same order on float64 (numpy's elementwise + - * are IEEE like the compiled code's), and atan2/asin
    from the C library through Python's math, as the compiled code calls them (numba without SVML). The
    metrics need no more than this and the positions, so ``heli-log metrics`` loads no compiled code;
    tests/test_viewers.py checks it against the compiled function bit for bit."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    s = np.minimum(np.maximum(2.0 * (w * y - z * x), -1.0), 1.0)
    out = np.empty((len(q), 3))
    out[:, 0] = _atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    out[:, 1] = _asin(s)
    out[:, 2] = _atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return out


def _block(log, name, rows, fields) -> np.ndarray:
    table = log.raw(name)
    in_order = len(rows) == len(table) and (rows == np.arange(len(rows))).all()  # no re-sent copies
    return table.columns(fields, None if in_order else rows)


def series_from_contents(
    log: logread.Log, thrust_fullscale: float, torque_fullscale: float, dt: float, extra: bool = False
) -> dict:
    """The metrics series (and with ``extra`` what the figures need too) of a log read by :func:`read_step_channels`."""
    stamps, rows = aligned_rows(log)
    if extra:
        odo = _block(log, "ODOMETRY", rows["ODOMETRY"], ODOMETRY_FIELDS)
        meas = _measurements(odo)
    else:  # positions, angles and body rates only: what the metrics use
        odo = _block(log, "ODOMETRY", rows["ODOMETRY"], METRIC_ODOMETRY_FIELDS)
        meas = np.full((len(stamps), 12), np.nan)
        meas[:, 0:3] = odo[:, 0:3]
        meas[:, 6:9] = euler_angles(odo[:, 3:7])
        meas[:, 9:12] = odo[:, 7:10]  # p, q, r: copied as they are (wire_state.odometry_to_state)
    meas = meas.astype(np.float32).astype(np.float64)  # as logged in-process: float32
    pos_fields = POS_FIELDS if extra else METRIC_POS_FIELDS
    att_fields = ATT_FIELDS if extra else METRIC_ATT_FIELDS
    pos = _block(log, "HELI_CTRL_POS", rows["HELI_CTRL_POS"], pos_fields)
    att = _block(log, "HELI_CTRL_ATT", rows["HELI_CTRL_ATT"], att_fields)
    truth = _block(log, "HELI_SIM_TRUTH", rows["HELI_SIM_TRUTH"], ("d1", "d2", "dfv", "dfmu"))
    ctl = _block(log, "HIL_ACTUATOR_CONTROLS", rows["HIL_ACTUATOR_CONTROLS"], ("controls",))
    cmd = np.column_stack((ctl[:, 0] * thrust_fullscale, ctl[:, 1:4] * torque_fullscale)).astype(np.float32)
    p = {f: pos[:, 3 * i : 3 * i + 3] for i, f in enumerate(pos_fields)}
    a = {f: att[:, 3 * i : 3 * i + 3] for i, f in enumerate(att_fields)}
    series = {
        "t": stamps.astype(np.int64) * 1e-6, "dt": dt, "lost": False, "truncated": log.truncated,
        "state": np.hstack((meas[:, 0:3], meas[:, 6:9])),
        "ref": np.hstack((p["pos_r"], a["att_r"])),
        "low": np.hstack((p["bound_low"], a["bound_low"])),
        "up": np.hstack((p["bound_up"], a["bound_up"])),
        "thrust": cmd[:, 0].astype(np.float64), "torque": cmd[:, 1:4].astype(np.float64),
        "d1_hat": p["d1_hat"], "d2_hat": a["d2_hat"],
        "d1_lumped": truth[:, 0:3] + truth[:, 6:9] - p["fls1"],
        "d2_lumped": truth[:, 3:6] + truth[:, 9:12] - a["fls2"],
        "positions": meas[:, 0:3],
        # P_c, P_d, Omega - delta3, body rates, and the torque limit (the wire's full scale)
        "pos_c": p["pos_c"], "pos_d": p["pos_d"], "z3": a["z3"], "rates": meas[:, 9:12],
        "torque_max": torque_fullscale,
    }  # fmt: skip
    if extra:
        series.update({
            "desired": np.hstack((p["pos_d"], a["att_d"])),  # P_d, and Omega_d from thrust extraction (60)
            "spa": np.hstack((p["pos_c"], a["att_c"])),  # SPA output before the DSC
            "velocity": meas[:, 3:6],
            "velocity_ref": meas[:, 3:6] - p["z2"], "rates_ref": meas[:, 9:12] - a["z4"],  # delta2, delta4
            "z1": p["z1"], "z2": p["z2"], "z4": a["z4"],
            "d1": truth[:, 0:3], "d2": truth[:, 3:6],
        })  # fmt: skip
    return series


def series_from_log(path, thrust_fullscale: float, torque_fullscale: float, dt: float,
                    sysid: int | None = None) -> dict:  # fmt: skip
    return series_from_contents(read_step_channels(path, sysid=sysid), thrust_fullscale, torque_fullscale, dt)


def read_frames(path, names=NAMES) -> tuple[dict[str, dict[int, tuple]], bool]:
    """{name: {time_usec: struct items}} of the raw frames (first copy per stamp), truncated flag.

    Kept for scripts written against the first version; one Python tuple per message, so slow."""
    log = read_step_channels(path, names)
    out = {}
    for n in names:
        table = log.raw(n)
        uniq, idx = _first_rows(table)
        out[n] = {int(s): tuple(table.items[i].tolist()) for s, i in zip(uniq, idx, strict=True)}
    return out, log.truncated


def run_parameters(log: logread.Log) -> tuple[float, float, float]:
    """(thrust full scale N, torque full scale N m, dt s) from the run metadata, else the defaults of
    the wire (README: 40 kN, 20 kN m) and the step seen in the log."""
    meta = log.run
    thrust = float(meta.get("thrust_fullscale", 40000.0))
    torque = float(meta.get("torque_fullscale", 20000.0))
    if "dt" in meta:
        return thrust, torque, float(meta["dt"])
    stamps = np.unique(log.raw("ODOMETRY").column("time_usec"))
    step = np.median(np.diff(stamps)) * 1e-6 if stamps.size > 1 else 0.001
    return thrust, torque, float(step)


def load(path, extra: bool = False, sysid: int | None = None) -> tuple[dict, logread.Log]:
    """(series, log) of a run log, as ``heli-log`` scores and draws it: full-scale values and dt from
    the run metadata, ``lost`` from the simulator's log line; LogError if no step is complete. ``sysid``: that
    vehicle's channels (None: the first source of each)."""
    log = read_step_channels(path, sysid=sysid)
    thrust, torque, dt = run_parameters(log)
    series = series_from_contents(log, thrust, torque, dt, extra=extra)
    if len(series["t"]) == 0:
        raise LogError(f"{path}: no step has all of {', '.join(NAMES)}")
    series["lost"] = vehicle_lost(log, sysid)
    series["thrust_fullscale"], series["torque_fullscale"] = thrust, torque
    return series, log


def vehicle_lost(log: logread.Log, sysid: int | None = None) -> bool:
    """The simulator's log line when it stops on a lost vehicle (simulator/vehicle.py, VehicleLost): of vehicle
    ``sysid`` when the line names its system (a world's simulator logs every vehicle's lines under one name;
    a line naming no system, as older logs' do, is any vehicle's)."""
    for topic, entries in log.json.items():
        if not topic.startswith("/log/"):
            continue
        for _t, e in entries:
            message = str(e.get("message", ""))
            if "vehicle lost" not in message:
                continue
            named = LOST_SYSTEM.search(message)
            if sysid is None or named is None or int(named.group(1)) == sysid:
                return True
    return False
