"""An in-process run (:class:`~helisitl.run.inprocess.RunLog`) written as the recorder would have logged it.

``heli-sitl run --in-process`` has no bus and so no recorder; to inspect such runs with the same
tools (heli-log, Foxglove, the ablation report) this writes the channels the processes would have
put on the bus, with the recorder's layout (:mod:`helisitl.logs.channels`: ``/raw/<s>/<c>/<NAME>`` frames
packed by the dialect's generated code, ``/mav/...`` JSON with the same schemas decimated by the same rule,
the per-step messages at ``channels.JSON_RATE_HZ``; ``/log/<process>`` lines), ``log_time`` = the message's own
simulated time stamp, else the last one written):

    1/220 (simulator)  ODOMETRY, HELI_SIM_TRUTH
    1/1   (autopilot)  HIL_ACTUATOR_CONTROLS, HELI_CTRL_POS, HELI_CTRL_ATT, HELI_CTRL_USER (a user's
                       controller's signals, when it publishes any), and ATTITUDE at 20 Hz (the telemetry
                       that gives Foxglove the angles in degrees; the other telemetry is left out)

What is exact and what is not: the RunLog keeps the measured state (Euler angles, NED velocity),
not the ODOMETRY floats it came from, so ODOMETRY is rebuilt from it. Positions and body rates go
through unchanged, so position metrics (Table 3) read back bit for bit; angles and velocities come
back within a float32 rounding (~1e-7). Controls are the commands divided by the full-scale values,
rounded to float32 as on the wire. ``publish_time`` is the simulated time too: there was no wall
clock to record. About 15 s per 180 s run (pymavlink packs ~8 us per frame).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from helisitl.core.ctrl_layout import O_ATT_D, O_POS_D, O_THRUST
from helisitl.core.jit import njit
from helisitl.core.wire_state import ODOMETRY_FIELDS, state_to_odometry
from helisitl.protocol import codec, dialect
from helisitl.protocol.constants import ATTITUDE_PERIOD_US, AUTOPILOT_COMPID, SIM_COMPID
from helisitl.protocol.frames import HEADER_V2
from helisitl.protocol.jsonform import layouts

from .channels import (
    FOXGLOVE_LOG_SCHEMA,
    LOG_PREFIX,
    RAW_ENCODING,
    RAW_PREFIX,
    RECORDER_METADATA,
    MessageChannel,
    SchemaRegistry,
    json_channel,
    json_periods,
    open_log,
)
from .run_metadata import collect_run_metadata

SIM, AUTOPILOT = (1, SIM_COMPID), (1, AUTOPILOT_COMPID)
LOG_LEVEL_FATAL = 5
POS_VECTORS = slice(O_POS_D, O_POS_D + 3 * codec.CTRL_POS_VECTORS)  # of the controller's output buffer
ATT_VECTORS = slice(O_ATT_D, O_ATT_D + 3 * codec.CTRL_ATT_VECTORS)


class LogWriter:
    """Frames and log lines into an MCAP file laid out like the recorder's."""

    def __init__(
        self,
        path,
        metadata: dict[str, str] | None = None,
        *,
        json_rate_hz: float | None = None,
        json_rates: dict[str, float] | None = None,
    ):
        self.path = Path(path)
        self._file, self.writer = open_log(self.path, metadata, library="heli-sitl logwrite")
        self._mavs = {}
        self._channels: dict[tuple, MessageChannel] = {}  # (source, name) -> its channels
        self._json_default, self._json_by_name = json_periods(json_rate_hz, json_rates)
        self._log_channels: dict[str, int] = {}
        self._schemas = SchemaRegistry(self.writer)
        self._layouts = {layout.name: layout for layout in layouts().values()}
        self.frames = self.logs = 0
        self.last_time_usec = 0

    def mav(self, source: tuple[int, int]):
        """The MAVLink encoder of a source (sysid, compid): its sequence numbers run per source."""
        if source not in self._mavs:
            self._mavs[source] = dialect.new_mav(*source)
        return self._mavs[source]

    def message(self, source: tuple[int, int], msg) -> None:
        """Pack ``msg`` as ``source`` and log it, stamped with its ``time_usec``."""
        frame = bytes(msg.pack(self.mav(source)))
        layout = self._layouts[msg.msgname]
        key = (source, layout.name)
        channel = self._channels.get(key)
        if channel is None:
            tail = f"{source[0]}/{source[1]}/{layout.name}"
            period = self._json_by_name.get(layout.name, self._json_default)
            json_id = json_channel(self._schemas, tail, layout, period)
            raw_id = self.writer.register_channel(RAW_PREFIX + tail, RAW_ENCODING, 0)
            channel = self._channels[key] = MessageChannel(layout, raw_id, json_id, period)
        payload = frame[HEADER_V2 : HEADER_V2 + frame[1]]
        stamp = layout.stamp(payload)
        if stamp is not None:
            self.last_time_usec = stamp // 1000
        ns = self.last_time_usec * 1000 if stamp is None else stamp
        self.writer.add_message(channel.raw_id, ns, frame, ns)
        self.frames += 1
        if channel.json_due(ns):
            self.writer.add_message(channel.json_id, ns, layout.to_json(layout.unpack(payload)).encode(), ns)

    def log_line(self, process: str, message: str, level: int = 2, time_usec: int | None = None) -> None:
        channel = self._log_channels.get(process)
        if channel is None:
            sid = self._schemas.id("foxglove.Log", FOXGLOVE_LOG_SCHEMA)
            channel = self._log_channels[process] = self.writer.register_channel(LOG_PREFIX + process, "json", sid)
        ns = (self.last_time_usec if time_usec is None else time_usec) * 1000
        entry = {"timestamp": {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}, "level": level,
                 "message": message, "name": process, "file": "", "line": 0}  # fmt: skip
        self.writer.add_message(channel, ns, json.dumps(entry).encode(), ns)
        self.logs += 1

    def finish(self) -> Path:
        counts = {"frames": self.frames, "logs": self.logs, "last_time_usec": self.last_time_usec,
                  "writer": "in-process (heli-sitl logwrite), no receive side"}  # fmt: skip
        self.writer.add_metadata(RECORDER_METADATA, {k: str(v) for k, v in counts.items()})
        self.writer.finish()
        self._file.close()
        return self.path


@njit
def _odometry(meas, out):
    for i in range(meas.shape[0]):
        state_to_odometry(meas[i], out[i])


def write_runlog(run, path, metadata: dict[str, str], thrust_fullscale: float, torque_fullscale: float) -> Path:
    """Write ``run`` (a RunLog) to ``path``; ``metadata`` becomes the ``heli-sitl.run`` record."""
    n = len(run.t)
    odometry = np.empty((n, ODOMETRY_FIELDS))
    _odometry(run.meas.astype(np.float64), odometry)
    odometry = odometry.astype(np.float32).tolist()
    controls = np.zeros((n, 16), np.float32)
    controls[:, 0] = run.cmd[:, 0].astype(np.float64) / thrust_fullscale
    controls[:, 1:4] = run.cmd[:, 1:4].astype(np.float64) / torque_fullscale
    controls = controls.tolist()
    out, truth, meas = run.out.tolist(), run.truth.tolist(), run.meas.tolist()
    stamps = np.round(np.asarray(run.t) * 1e6).astype(np.int64).tolist()
    signals = getattr(run, "signals", None) or {}
    names = codec.ctrl_user_names(list(signals)) if signals else None
    signal_rows = np.column_stack(list(signals.values())).tolist() if signals else None
    writer = LogWriter(path, metadata)
    ap = writer.mav(AUTOPILOT)
    try:
        for k in range(n):
            t_us, f, o, tr = stamps[k], odometry[k], out[k], truth[k]
            writer.message(SIM, codec.odometry(t_us, f))
            writer.message(AUTOPILOT, codec.actuator_controls(t_us, controls[k], armed=True))
            writer.message(AUTOPILOT, codec.ctrl_pos(t_us, o[POS_VECTORS], o[O_THRUST]))
            writer.message(AUTOPILOT, codec.ctrl_att(t_us, o[ATT_VECTORS]))
            writer.message(SIM, codec.sim_truth(t_us, tr))
            if names is not None:
                writer.message(AUTOPILOT, codec.ctrl_user(t_us, signal_rows[k], names))
            if t_us % ATTITUDE_PERIOD_US == 0:
                m = meas[k]
                writer.message(AUTOPILOT, ap.attitude_encode(t_us // 1000, m[6], m[7], m[8], m[9], m[10], m[11]))
        if run.lost:
            # the line heli-sim logs when it stops on a lost vehicle; heli-log reads "lost" from it
            t_lost = (stamps[-1] if stamps else 0) + round(run.dt * 1e6)
            writer.log_line("sim", f"vehicle lost at t = {t_lost * 1e-6:.3f} s", LOG_LEVEL_FATAL)
        else:
            writer.log_line("sim", f"finished: {n} steps (in-process run)")
    finally:
        writer.finish()
    return writer.path


def runlog_metadata(sc, *, seed: int, duration: float, label: str | None = None, **extra) -> dict[str, str]:
    """The ``heli-sitl.run`` record of an in-process run (as the launcher writes for process runs)."""
    fields = {"scenario": sc.name, "seed": seed, "duration": duration, "mode": "in-process",
              "thrust_fullscale": sc.gains.thrust_fullscale, "torque_fullscale": sc.gains.torque_fullscale,
              # dt: the period of the logged rows (one per control frame), as the launcher writes it
              "dt": sc.control_dt_us * 1e-6, "plant_dt": sc.dt, "control_rate_hz": sc.control_rate_hz}  # fmt: skip
    if label is not None:
        fields["run"] = label
    fields.update(extra)
    return collect_run_metadata(**fields)
