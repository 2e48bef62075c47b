"""``heli-autopilot``: the autopilot process, a thin shell around ``autopilot.controller``.

The process does the lockstep, the control step, the modes and the mission glue; the services
are sans-IO classes it wires to the bus: :mod:`autopilot.commands` (COMMAND_LONG, COMMAND_INT, SET_MODE),
:mod:`autopilot.parameters`, :mod:`autopilot.telemetry`, :mod:`autopilot.reference_service`
(HELI_TRAJECTORY / HELI_BOUNDARY), :mod:`autopilot.failsafes`, :mod:`autopilot.arming`,
:mod:`autopilot.timesync` and :mod:`autopilot.mission`. The service messages come on one subscription
over all their names (:data:`SERVICE_NAMES`), so each sender's messages are handled in the order it
sent them, whatever their names (a MISSION_ACK closing a download, then the MISSION_COUNT of an upload).

Per state (ODOMETRY from the simulator, one per control frame): measurement through the same
``wire_state`` functions as the in-process loop, the compiled controller step (its dt the frame
period), HIL_ACTUATOR_CONTROLS back echoing the state's ``time_usec`` on the private lockstep
line (:func:`helisitl.transport.bus.lockstep_key`; the state comes on the simulator's; this end of the
exchange is :class:`helisitl.transport.lockstep.LockstepAnswerer`), then HIL_ACTUATOR_CONTROLS,
HELI_CTRL_POS and HELI_CTRL_ATT to the run's ``mav/`` keys in batches of
up to ``BATCH_SPAN_US`` (100 ms) of simulated time (:class:`helisitl.transport.bus.FrameBatcher`), for the log. These go
through precompiled packers of the :mod:`helisitl.protocol.codec` layouts and the state through a
value reader: no message objects on the hot path. The services are looked at every ``POLL_S`` of
wall time, not every frame.

Services (MAVLink, over the bus or the UDP bridge):
- HEARTBEAT from component 1 (MAV_TYPE_HELICOPTER, MAV_AUTOPILOT_GENERIC), custom modes
  0 standby (controller off, zero command), 1 trajectory (fly the reference table),
  2 hold (hold the position where the mode was entered), 3 mission (fly the uploaded
  mission; ArduCopter's number for AUTO, so MAVProxy's ``mode AUTO`` selects it); arming with
  MAV_CMD_COMPONENT_ARM_DISARM (a disarm in flight refused unless forced, and so is mode standby,
  arming refused while not ready: :mod:`autopilot.arming`), modes with MAV_CMD_DO_SET_MODE or SET_MODE; COMMAND_ACK;
  MAV_CMD_REQUEST_MESSAGE, SET_MESSAGE_INTERVAL, GET_MESSAGE_INTERVAL (:mod:`autopilot.commands`).
- Missions (:mod:`autopilot.mission`, the MAVLink mission protocol): in mode mission the
  desired X, Y, Z, psi come from the waypoint trajectory (:mod:`autopilot.waypoints`) instead
  of the reference table, and go through the SPA like any desired signal; MISSION_CURRENT
  (1 Hz and on change), MISSION_ITEM_REACHED; MAV_CMD_MISSION_START, DO_SET_MISSION_CURRENT.
  A lost ground station does not stop a mission (it is autonomous by design).
- HELI_TRAJECTORY / HELI_BOUNDARY updates (validated by :mod:`autopilot.references`, acked
  with a HELI_RESULT, switched in at their activation time), HELI_BOUNDARY_REQUEST.
- Parameters (:mod:`autopilot.parameters`: the gains and SYSID_MYGCS), AUTOPILOT_VERSION on request,
  TIMESYNC answered in simulated time (ns), PING answered, STATUSTEXT for events.
- Telemetry paced in simulated time: HEARTBEAT, SYS_STATUS, EXTENDED_SYS_STATE,
  HOME_POSITION, GPS_GLOBAL_ORIGIN, HELI_LINK_STATS at 1 Hz, ATTITUDE and LOCAL_POSITION_NED
  at 20 Hz, GLOBAL_POSITION_INT at 10 Hz (flat-earth offset from a fixed origin), VFR_HUD at 4 Hz,
  each by default (MAV_CMD_SET_MESSAGE_INTERVAL changes them).
  Before the first state, HEARTBEAT goes out once per wall second so ground stations find us.
- Failsafes, in simulated time: no state for ``--state-gap`` s (SYSTEM_TIME runs on while
  ODOMETRY stops) holds the last command and reports it; a ground station whose HEARTBEAT
  was seen and then stops for ``--gcs-timeout`` s (simulated and wall: the GCS beats in wall
  time) switches trajectory to hold; a controller output that is not finite or beyond float32
  holds the last command, restarts the controller at the next frame and reports it once.

Authority (issue 12): the state and the clock are taken from the simulator only (this system,
component ``SIM_COMPID``: the subscriptions name it and a SYSTEM_TIME from anyone else is counted
and dropped); the ground-station timer counts only the HEARTBEATs of the parameter SYSID_MYGCS
(ArduPilot's name; ``--gcs-sysid`` is its start value). A message a service cannot take is counted and
reported, never the end of the process.
STATUSTEXT longer than one frame goes out in MAVLink 2 chunks (id, chunk_seq).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from helisitl.core import scenario as scenario_mod
from helisitl.core.signal_eval import evaluate_references
from helisitl.core.wire_state import ODOMETRY_FIELDS, fits_float32, normalise_command, odometry_to_state
from helisitl.protocol import codec
from helisitl.protocol.constants import (
    AUTOPILOT_COMPID,
    GCS_SYSID,
    HOLD,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_FAILED,
    MAV_RESULT_UNSUPPORTED,
    MAV_TYPE_GCS,
    MISSION,
    MISSION_MODE_ACTIVE,
    MISSION_MODE_SUSPENDED,
    MISSION_STATE_ACTIVE,
    MISSION_STATE_COMPLETE,
    MISSION_STATE_NO_MISSION,
    MISSION_STATE_NOT_STARTED,
    MISSION_STATE_PAUSED,
    MISSION_TOTAL_NONE,
    MODE_NAMES,
    SEVERITY_CRITICAL,
    SEVERITY_INFO,
    SEVERITY_WARNING,
    SIM_COMPID,
    STANDBY,
    TRAJECTORY,
)
from helisitl.transport import bus as busmod
from helisitl.transport.lockstep import LockstepAnswerer

from . import arming, registry
from . import gains as gains_mod
from . import mission as mission_mod
from . import references as refs_mod
from . import waypoints as wp_mod
from .commands import CommandService
from .controller import O_ATT_D, O_POS_D, O_THRUST, REF_LOW, REF_SIZE, REF_UP, new_buffers, run_step
from .events import Refusals, reply, statustext_chunks
from .failsafes import Failsafes
from .parameters import ParameterService
from .reference_service import ReferenceService
from .telemetry import DEFAULT_ORIGIN, STATE_MESSAGES, STREAM_US, Telemetry, VehicleView
from .telemetry import heartbeat as heartbeat_reply
from .timesync import ping_reply, timesync_reply

COMMAND_NAMES = ("COMMAND_LONG", "COMMAND_INT", "SET_MODE", "PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET",
                 "HELI_TRAJECTORY", "HELI_BOUNDARY", "HELI_BOUNDARY_REQUEST", "HEARTBEAT", "TIMESYNC",
                 "PING")  # fmt: skip
MISSION_NAMES = ("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST", "MISSION_REQUEST_INT",
                 "MISSION_REQUEST", "MISSION_ACK", "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT",
                 *mission_mod.PARTIAL_LISTS)  # fmt: skip
# one subscription over all of them, other processes' only (we send some ourselves: downloads, acks, TIMESYNC)
SERVICE_NAMES = MISSION_NAMES + COMMAND_NAMES
PARAMETER_NAMES = ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET")
REFERENCE_NAMES = ("HELI_TRAJECTORY", "HELI_BOUNDARY", "HELI_BOUNDARY_REQUEST")
# frames nobody waits on: zenoh may batch them (the lockstep answer and the service replies go express)
BATCHED_NAMES = ("ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT",
                 "VFR_HUD", "SYS_STATUS", "EXTENDED_SYS_STATE", "HOME_POSITION", "GPS_GLOBAL_ORIGIN",
                 "HELI_LINK_STATS")  # fmt: skip
POLL_S = 0.002  # wall seconds between looks at the service subscription while states stream in
INPUT_BUDGET_S = 0.005  # wall seconds of service messages per look at most (poll_inputs)
INPUT_CAPACITY = 1 << 14  # service messages queued at most (a flood beyond is dropped by the bus and counted)
REFUSAL_QUIET_S = 1.0  # wall seconds in which the same refusal is said once (a flood of refused commands)


class Autopilot:
    def __init__(self, sc, bus, *, origin=DEFAULT_ORIGIN, state_gap_s=0.1, gcs_timeout_s=5.0, rate_hz=None,
                 references: refs_mod.References | None = None, local_scale: float = 0.0, gains=None,
                 gcs_sysid: int = GCS_SYSID):  # fmt: skip
        # sc: the parsed scenario (helisitl.core.scenario.ScenarioData); gains built from it unless given
        self.sc, self.bus = sc, bus
        self.parameters = ParameterService(gains_mod.from_scenario(sc) if gains is None else gains,
                                           gcs_sysid=gcs_sysid, own_sysid=bus.sysid)  # fmt: skip
        self.origin = origin
        self.failsafes = Failsafes(int(state_gap_s * 1e6), int(gcs_timeout_s * 1e6), gcs_sysid=gcs_sysid,
                                   own_sysid=bus.sysid)  # fmt: skip
        self.simulator = (bus.sysid, SIM_COMPID)  # the only source of the state and the clock
        self.refusals = Refusals()
        self.input_errors = 0  # messages a service raised on (counted and reported, never fatal)
        self._text_id = 0  # STATUSTEXT id of the last chunked text
        self._refusals_said: dict[str, float] = {}  # refusal text -> wall time it was last said
        self.refusals_unsaid = 0  # refusals not said again within REFUSAL_QUIET_S
        self.ctrl_period_us = sc.control_dt_us if rate_hz is None else int(round(1e6 / rate_hz))
        # one state per control frame paces telemetry: no stream can go faster
        self.telemetry = Telemetry(origin, min_interval_us=self.ctrl_period_us)
        self.commands = CommandService(self, sysid=bus.sysid)
        self.parameters.control_dt_s = self.ctrl_period_us * 1e-6  # PARAM_SET keeps the filters stable at it
        self.refs = references or refs_mod.References.from_table(refs_mod.reference_table(sc))
        self.references = ReferenceService(self.refs)
        # the per-frame messages: a value reader and precompiled packers (no message objects)
        sim_source = f"{self.simulator[0]}/{self.simulator[1]}"
        self.odometry = bus.subscribe_values("ODOMETRY", capacity=1 << 14, lockstep=True, source=sim_source)
        self._pack_pos, self._pack_att = bus.packer("HELI_CTRL_POS"), bus.packer("HELI_CTRL_ATT")
        self._answer_batch = bus.batcher("HIL_ACTUATOR_CONTROLS")
        # the answering end of the lockstep: one answer per state, the same frame again for a re-sent one
        answer_line = bus.lockstep_publisher("HIL_ACTUATOR_CONTROLS")
        self.lockstep = LockstepAnswerer(bus.packer("HIL_ACTUATOR_CONTROLS"), answer_line, self._answer_batch.add)
        self._lockstep_answer = self.lockstep.answer  # the per-frame call, bound
        self._pos_batch, self._att_batch = bus.batcher("HELI_CTRL_POS"), bus.batcher("HELI_CTRL_ATT")
        self._batches = (self._answer_batch, self._pos_batch, self._att_batch)
        self.clock = bus.subscribe(f"{sim_source}/mav/SYSTEM_TIME", capacity=1 << 14)
        # every service message on one subscription: each sender's in the order it sent them
        self.inputs = bus.subscribe("*", names=SERVICE_NAMES, remote_only=True, capacity=INPUT_CAPACITY)
        self.missions = mission_mod.MissionServer(origin, envelope=lambda: self.refs.position_envelope(
            self.sim_now_us), local_scale=local_scale)  # fmt: skip
        self.mission_run = wp_mod.MissionRun([])
        self.mission_seq = 0  # the current mission item (MISSION_CURRENT)
        self.mission_start = None  # (point, heading) to start from at the next control step, or None
        self.mission_restart = True
        self.armed, self.mode = False, STANDBY
        self.ctrl = new_buffers()
        self.started = False
        self.refs_now = np.empty(REF_SIZE)
        self.fields = np.empty(ODOMETRY_FIELDS)
        self._decoded = np.empty(ODOMETRY_FIELDS)  # on_state's decoded fields
        self.meas = np.zeros(12)
        self.controls = np.zeros(16)
        self.hold_point = (0.0, 0.0, 0.0, 0.0)  # x, y, z, psi held in mode hold
        self.last_state_us = None
        self.last_ctrl_us = None
        self.sim_now_us = 0
        self.steps = 0
        bus.batched.update(BATCHED_NAMES)
        self._warm_up()

    def _warm_up(self) -> None:
        """Load the compiled functions now (from numba's cache), not on the first state of a run."""
        state, cmd, out, work = new_buffers()
        fields = np.zeros(ODOMETRY_FIELDS)
        fields[3] = 1.0
        odometry_to_state(fields, self.meas)
        evaluate_references(self.refs.table, 0.0, self.refs_now)
        run_step(self.meas, self.refs_now, self.gains, state, self.sc.dt, True, cmd, out, work)
        normalise_command(cmd, self.gains.thrust_fullscale, self.gains.torque_fullscale, self.controls)
        self.meas[:] = 0.0
        self.controls[:] = 0.0

    @property
    def gains(self):
        """The gains in force (PARAM_SET may change them in flight)."""
        return self.parameters.gains

    @property
    def state_lost(self) -> bool:
        return self.failsafes.state_lost

    @property
    def ctrl_fault(self) -> bool:
        """The controller's last output did not fit the wire (non-finite): the last command is held."""
        return self.failsafes.ctrl_fault

    # -- helpers ------------------------------------------------------------------------
    def send(self, replies) -> None:
        for r in replies:
            self._publish(getattr(self.bus.mav, r.name.lower() + "_encode")(**r.fields))

    def _publish(self, msg) -> None:
        """A service frame; the log batches go first once it is far ahead of them in sequence numbers (the
        recorder counts loss from the 8-bit numbers: issue 12, a reply burst read as thousands lost)."""
        seq = self.bus.publish(msg)[4]
        for batch in self._batches:
            batch.bound(seq)

    def report(self, statuses) -> None:
        for st in statuses:
            self.status(st.text, st.severity)

    def refuse(self, text: str) -> None:
        """A refusal's reason, said once per REFUSAL_QUIET_S of wall time: each refused command is answered
        with its MAV_RESULT, but a flood of them must not become a flood of STATUSTEXT."""
        now = time.monotonic()
        if now - self._refusals_said.get(text, -REFUSAL_QUIET_S) < REFUSAL_QUIET_S:
            self.refusals_unsaid += 1
            return
        if len(self._refusals_said) > 256:
            self._refusals_said.clear()
        self._refusals_said[text] = now
        self.status(text, SEVERITY_WARNING)

    def status(self, text: str, severity: int = SEVERITY_INFO) -> None:
        chunks = statustext_chunks(text, self._text_id % 0xFFFF + 1)
        if len(chunks) > 1:
            self._text_id = chunks[0][1]
        for chunk, text_id, seq in chunks:
            self._publish(self.bus.mav.statustext_encode(severity, chunk, text_id, seq))
        self.bus.log(text, {SEVERITY_CRITICAL: 50, SEVERITY_WARNING: 30}.get(severity, 20),
                     time_usec=self.sim_now_us)  # fmt: skip

    def _answer(self, t_us: int) -> None:
        """HIL_ACTUATOR_CONTROLS for the state at ``t_us``, on the line and to the log."""
        self._lockstep_answer(t_us, codec.actuator_controls_values(t_us, self.controls, self.armed))

    @property
    def last_answer_us(self) -> int:
        """The stamp of the last answer sent (-1 before the first)."""
        return self.lockstep.last_us

    @property
    def stale_states(self) -> int:
        """States older than the last one (reordered or duplicated samples), never stepped."""
        return self.lockstep.stale

    def _active(self) -> bool:
        return self.armed and self.mode in (TRAJECTORY, HOLD, MISSION)

    # -- the step -----------------------------------------------------------------------
    def on_state(self, msg) -> None:
        """A decoded ODOMETRY."""
        codec.odometry_fields(msg, self._decoded)
        self.on_state_values(msg.time_usec, self._decoded)

    def on_state_values(self, t_us: int, fields) -> None:
        """ODOMETRY's stamp and its 13 state floats (x y z, q, velocity, rates: wire order)."""
        if self.last_state_us is not None and t_us <= self.last_state_us:
            # a re-sent state is answered again (not stepped twice), an older one never (no step back in time)
            if self.lockstep.on_repeat(t_us, self.last_state_us):
                self._answer(t_us)
            return
        self.sim_now_us = max(self.sim_now_us, t_us)
        self.report(self.failsafes.on_state(t_us, self.last_state_us))  # a gap in the stamps is a loss too
        self.fields[:] = fields
        odometry_to_state(self.fields, self.meas)
        if self.refs.activate(t_us):
            self.status(f"references updated at t={t_us / 1e6:.2f} s")
        due = False
        if self._active():
            due = self.last_ctrl_us is None or t_us - self.last_ctrl_us >= self.ctrl_period_us
            if due:
                self._control(t_us)
        else:
            self.controls[:] = 0.0
            self.started = False
        self._answer(t_us)
        if due:  # after the answer: the simulator waits for that one only
            self._log_internals(t_us)
        self.last_state_us = t_us
        self.steps += 1
        self._telemetry(t_us)
        self._check_gcs(t_us)

    def _control(self, t_us: int) -> None:
        state, cmd, out, work = self.ctrl
        g = self.gains
        first_dt = self.ctrl_period_us * 1e-6  # = the in-process loop's controller dt
        dt = first_dt if self.last_ctrl_us is None or not self.started else (t_us - self.last_ctrl_us) * 1e-6
        evaluate_references(self.refs.table, t_us * 1e-6, self.refs_now)
        if self.mode == HOLD:  # only the desired point is held: boundary updates apply in every mode
            self.refs_now[0:4] = self.hold_point
        elif self.mode == MISSION:
            self._mission_desired(t_us)
        run_step(self.meas, self.refs_now, g, state, dt, not self.started, cmd, out, work)
        self.last_ctrl_us = t_us
        fits = fits_float32(cmd) and fits_float32(out)
        was_fault = self.ctrl_fault
        self.report(self.failsafes.on_controller_output(t_us, fits))
        if not fits:
            self._controller_fault(was_fault)  # self.controls keeps the last command that fitted
            return
        normalise_command(cmd, g.thrust_fullscale, g.torque_fullscale, self.controls)
        self.started = True

    def _controller_fault(self, was_fault: bool) -> None:
        """A non-finite (or beyond float32) controller output: hold the last command, restart the
        controller from the measured state at the next frame; the HEARTBEAT says CRITICAL at once."""
        self.started = False
        if not was_fault:
            self._heartbeat()

    def _log_internals(self, t_us: int) -> None:
        """HELI_CTRL_POS and HELI_CTRL_ATT of the control step at ``t_us``, into their batches."""
        out = self.ctrl[2]
        pos = codec.ctrl_pos_values(t_us, out[O_POS_D : O_POS_D + 3 * codec.CTRL_POS_VECTORS], out[O_THRUST])
        self._pos_batch.add(self._pack_pos(pos), t_us)
        att = codec.ctrl_att_values(t_us, out[O_ATT_D : O_ATT_D + 3 * codec.CTRL_ATT_VECTORS])
        self._att_batch.add(self._pack_att(att), t_us)

    def flush_batches(self) -> None:
        for batch in (self._answer_batch, self._pos_batch, self._att_batch):
            batch.flush()

    def _mission_desired(self, t_us: int) -> None:
        """Overwrite the desired X, Y, Z, psi with the waypoint trajectory (bounds stay the table's)."""
        t, r, m = t_us * 1e-6, self.refs_now, self.meas
        if self.mission_start is not None or not self.started:
            point, heading = self.mission_start or ((m[0], m[1], m[2]), m[8])
            self.mission_start = None
            self._mission_events(self.mission_run.start(t, point, heading, self._leg_index(self.mission_seq)))
        desired, events = self.mission_run.desired(t, (m[0], m[1], m[2]), r[REF_LOW:REF_LOW + 3], r[REF_UP:REF_UP + 3],
                                                   self.gains.spa_h_pos)  # fmt: skip
        r[0:4] = desired
        self._mission_events(events)

    def _leg_index(self, seq: int) -> int:
        """The first navigation leg at or after mission item ``seq``."""
        legs = self.mission_run.legs
        return next((i for i, leg in enumerate(legs) if leg.seq >= seq), len(legs))

    def _mission_events(self, events) -> None:
        mav = self.bus.mav
        for ev in events:
            if ev.kind == "current":
                self.mission_seq = ev.seq
                self._mission_current()
            elif ev.kind == "reached":
                self._publish(mav.mission_item_reached_encode(ev.seq))
                self.status(f"reached mission item {ev.seq}")
            elif ev.kind == "complete":
                self._mission_current()
                self.status("mission complete: holding the last point")
            elif ev.kind == "stalled":
                self.status(f"mission item {ev.seq} not reached within {wp_mod.STALL_WARNING_S:g} s of arriving",
                            SEVERITY_WARNING)  # fmt: skip

    def _mission_state(self) -> int:
        if not self.missions.legs:
            return MISSION_STATE_NO_MISSION
        if self.mission_run.done:
            return MISSION_STATE_COMPLETE
        if self.mode == MISSION:
            return MISSION_STATE_ACTIVE
        return MISSION_STATE_NOT_STARTED if self.mission_seq == 0 else MISSION_STATE_PAUSED

    def _mission_current_reply(self):
        total = len(self.missions.items) or MISSION_TOTAL_NONE
        mode = MISSION_MODE_ACTIVE if self.mode == MISSION else MISSION_MODE_SUSPENDED
        return reply("MISSION_CURRENT", self.mission_seq, total, self._mission_state(), mode)

    def _mission_current(self) -> None:
        self.send([self._mission_current_reply()])

    def _on_mission_message(self, msg) -> None:
        replies, events = self.missions.handle(msg, time.monotonic())
        self._mission_replies(replies, events)
        if msg.get_type() == "MISSION_SET_CURRENT" and not any(isinstance(e, mission_mod.SetCurrent) for e in events):
            self._mission_current()  # emitted whether or not the item changed (common.xml): here it did not

    def _mission_replies(self, replies, events) -> None:
        self.send(replies)
        for ev in events:
            if isinstance(ev, mission_mod.Installed):
                self._install_mission(ev)
            elif isinstance(ev, mission_mod.SetCurrent):
                self._set_mission_current(ev.seq)
            elif isinstance(ev, mission_mod.Refused):
                self.status(f"mission refused: {ev.why}", SEVERITY_WARNING)

    def _install_mission(self, ev) -> None:
        scale = {mission_mod.SPEC_SCALE: "", mission_mod.MAVPROXY_SCALE: ", local x/y read as 1e7"}[ev.local_scale]
        self.mission_run = wp_mod.MissionRun(list(ev.legs))
        self.mission_seq = 0
        if ev.items:
            self.status(f"mission of {len(ev.items)} items accepted{scale if self._has_local(ev.items) else ''}")
        else:
            self.status("mission cleared")
        if self.mode == MISSION:
            if ev.legs:  # a new mission while flying one: start it from where we are
                self._restart_mission_here()
            else:
                self._set_mode(HOLD)
        self._mission_current()

    @staticmethod
    def _has_local(items) -> bool:
        return any(i.frame == mission_mod.FRAME_LOCAL_NED and i.is_int for i in items)

    def _restart_mission_here(self) -> None:
        r = self.refs_now
        self.mission_start = ((r[0], r[1], r[2]), r[3]) if self.started else None

    def _set_mission_current(self, seq: int) -> None:
        self.mission_seq = seq
        if self.mode == MISSION:
            self._restart_mission_here()
        else:
            self.mission_run.done = False
        self._mission_current()

    def on_clock(self, msg) -> None:
        """SYSTEM_TIME: the simulator's clock goes on even when states stop (state-loss failsafe).
        From anyone else (a ground station's Unix time) it is counted and dropped."""
        sender = (msg.get_srcSystem(), msg.get_srcComponent())
        if sender != self.simulator:
            self.report(self.refusals.refuse("SYSTEM_TIME", sender, "the clock comes from the simulator only"))
            return
        t_us = msg.time_unix_usec
        self.sim_now_us = max(self.sim_now_us, t_us)
        holding, statuses = self.failsafes.on_clock(t_us, self.last_state_us)
        if statuses:
            self.report(statuses)
            self._heartbeat()
        if holding and t_us > self.last_answer_us:
            self._answer(t_us)  # hold the last safe command; lets a lockstep simulator go on

    def _check_gcs(self, t_us: int) -> None:
        # a ground station beats in wall time, the plant runs in simulated time: lost only when both
        # clocks say so (a lockstep run at 10x sees 10 simulated s between 1 Hz heartbeats)
        if not self.failsafes.gcs_lost(t_us, time.monotonic()):
            return
        if self._active() and self.mode == TRAJECTORY:
            self._set_mode(HOLD)
            self.status("FAILSAFE ground station lost: hold", SEVERITY_CRITICAL)
        else:
            self.status("ground station lost", SEVERITY_WARNING)

    # -- telemetry ----------------------------------------------------------------------
    def _heartbeat(self) -> None:
        self.send([heartbeat_reply(self.mode, self.armed, self.state_lost, self.ctrl_fault)])

    def _view(self) -> VehicleView:
        return VehicleView(self.mode, self.armed, self.state_lost, self._active(), self._mission_current_reply,
                           self.odometry.counters, self.ctrl_fault)  # fmt: skip

    def _telemetry(self, t_us: int) -> None:
        if self.telemetry.reports:
            self.report(self.telemetry.take_reports())
        v = self._view()
        self.send(self.telemetry.tick(t_us, self.meas, self.controls, mode=v.mode, armed=v.armed,
                                      state_lost=v.state_lost, active=v.active, mission_current=v.mission_current,
                                      link=v.link, ctrl_fault=v.ctrl_fault))  # fmt: skip

    # -- services -----------------------------------------------------------------------
    def _for_me(self, msg) -> bool:
        target = getattr(msg, "target_system", 0)
        return target in (0, self.bus.sysid)

    def _set_mode(self, mode: int) -> int:
        if mode not in MODE_NAMES:
            return MAV_RESULT_UNSUPPORTED
        if mode == TRAJECTORY and not self.refs.has_trajectory:
            return MAV_RESULT_DENIED
        if mode == STANDBY and (refused := arming.standby_refusal(self._active())) is not None:
            self.refuse(refused[1])
            return refused[0]
        if mode == MISSION and not self.missions.legs:
            self.refuse("mode mission denied: no mission")
            return MAV_RESULT_DENIED
        if mode == MISSION and self.mode != MISSION:
            if self.mission_run.done:  # a finished mission flies again from its start
                self.mission_seq = 0
            self._restart_mission_here()
        if mode == HOLD:
            m = self.meas
            self.hold_point = (m[0], m[1], m[2], m[8])
        if mode != self.mode:
            self.mode = mode
            self.status(f"mode {MODE_NAMES[mode]}")
        return MAV_RESULT_ACCEPTED

    # what CommandService applies commands through
    def arm(self, arm: bool, force: bool = False) -> int:
        ready = arming.Readiness(flying=self._active(), state_lost=self.state_lost, ctrl_fault=self.ctrl_fault,
                                 state_finite=self.telemetry.state_finite)  # fmt: skip
        refused = arming.refusal(arm, False, self.armed, ready)
        if refused is not None and not force:
            self.refuse(refused[1])
            return refused[0]
        if arm != self.armed:
            self.armed = arm
            if refused is not None:  # what the check would have refused, forced through
                self.status(("armed" if arm else "disarmed") + f" (forced past: {refused[1]})", SEVERITY_CRITICAL)
            else:
                self.status("armed" if arm else "disarmed")
        return MAV_RESULT_ACCEPTED

    def set_mode(self, mode: int) -> int:
        return self._set_mode(mode)

    def start_mission(self, first: int, last: int = 0) -> int:
        n = len(self.missions.items)
        if last not in (0, n - 1):  # the mission always runs to its end
            self.refuse(f"mission start: last item {last} refused (the mission runs to item {n - 1})")
            return MAV_RESULT_DENIED
        if self.missions.legs and 0 <= first < max(n, 1):
            self.mission_seq = first
            self.mission_run.done = False
            if self.mode == MISSION:
                self._restart_mission_here()
        return self._set_mode(MISSION)

    def set_mission_current(self, seq: int, reset: bool = False) -> int:
        """MAV_CMD_DO_SET_MISSION_CURRENT: -1 keeps the current item (with ``reset``: a finished mission
        may fly again); an item out of range is MAV_RESULT_FAILED, as common.xml says."""
        if seq == -1 and self.missions.items:
            seq = self.mission_seq
        if not 0 <= seq < len(self.missions.items):
            self.refuse(f"no mission item {seq}")
            return MAV_RESULT_FAILED
        if reset:
            self.mission_run.done = False
        self._set_mission_current(seq)
        return MAV_RESULT_ACCEPTED

    def message_now(self, name: str):
        """MAV_CMD_REQUEST_MESSAGE of a stream: the message now, or with the first state when it needs one
        (an empty list); None when ``name`` is no stream."""
        if name not in STREAM_US:
            return None
        if name in STATE_MESSAGES:  # from the state of the next frame, which is when it is seen
            self.telemetry.request(name)
            return []
        return [self.telemetry.message(name, self.sim_now_us, self.meas, self.controls, self._view())]

    def set_message_interval(self, name: str, interval_us: int) -> str | None:
        return self.telemetry.set_interval(name, interval_us)

    def message_interval(self, name: str) -> int:
        return self.telemetry.interval(name)

    def on_input(self, msg) -> None:
        """One service message; whatever a service raises on it is counted and reported, not fatal."""
        try:
            self._dispatch(msg)
        except Exception as exc:  # noqa: BLE001 - no field value from the wire may kill the autopilot
            self.input_errors += 1
            if self.input_errors <= 10:
                self.status(f"{msg.get_type()} dropped: {type(exc).__name__}: {exc}", SEVERITY_WARNING)

    def _dispatch(self, msg) -> None:
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            sender = (msg.get_srcSystem(), msg.get_srcComponent())
            if self.failsafes.watches(sender[0], msg.type):
                self.failsafes.on_gcs_heartbeat(self.sim_now_us, time.monotonic())
            elif msg.type == MAV_TYPE_GCS:  # a ground station the vehicle does not watch
                why = f"the ground station watched is system {self.failsafes.gcs_sysid}"
                self.report(self.refusals.refuse("HEARTBEAT", sender, why))
            return
        if kind == "TIMESYNC":
            self.send(timesync_reply(msg, self.sim_now_us))
            return
        if kind == "PING":
            self.send(ping_reply(msg))
            return
        if not self._for_me(msg):
            return
        if kind.startswith("MISSION_"):
            self._on_mission_message(msg)
        elif kind in ("COMMAND_LONG", "COMMAND_INT", "SET_MODE"):
            replies, beat = self.commands.handle(msg)
            self.send(replies)
            for st in self.commands.take_reports():
                self.refuse(st.text)
            if beat:
                self._heartbeat()
        elif kind in PARAMETER_NAMES:
            replies, statuses = self.parameters.handle(msg)
            self.report(statuses)
            self.send(replies)
            self.failsafes.gcs_sysid = self.parameters.gcs_sysid  # SYSID_MYGCS may have changed
        elif kind in REFERENCE_NAMES:
            replies, statuses = self.references.handle(msg, self.sim_now_us)
            self.send(replies)
            self.report(statuses)

    # -- the loop -----------------------------------------------------------------------
    def poll_inputs(self) -> None:
        """The service subscription, in arrival order, for at most INPUT_BUDGET_S of wall time: a flood of
        requests is served a slice at a time (the rest waits for the next look) and never holds up the
        lockstep (issue 12: under a hostile burst on a loaded machine one look at 19 x 64 refusals took
        over 5 s, and the simulator gave up waiting for its answer)."""
        deadline = time.monotonic() + INPUT_BUDGET_S
        while (msg := self.inputs.try_recv()) is not None:
            self.on_input(msg)
            if time.monotonic() >= deadline:
                break
        for msg in self.clock.drain():
            self.on_clock(msg)
        self._mission_replies(*self.missions.tick(time.monotonic()))

    def run(self, stop=lambda: False) -> None:
        last_beat = next_poll = 0.0
        while not stop():
            msg = self.odometry.wait(0.02)  # blocks inside zenoh: one hand-off per state
            if msg is not None:
                for tick in self.clock.drain():  # the clock before the state it precedes: a gap shows
                    self.on_clock(tick)
                self.on_state_values(msg[codec.ODOMETRY_STAMP], msg[codec.ODOMETRY_STATE])
                for _ in range(50):  # keep up with the lockstep stream, poll services in between
                    nxt = self.odometry.try_recv()
                    if nxt is None:
                        break
                    self.on_state_values(nxt[codec.ODOMETRY_STAMP], nxt[codec.ODOMETRY_STATE])
            else:  # no state for 20 ms of wall time: what is gathered for the log goes out now
                self.flush_batches()
            # services every POLL_S of wall time, not every frame
            if msg is None or time.monotonic() >= next_poll:
                next_poll = time.monotonic() + POLL_S
                self.poll_inputs()
            if self.last_state_us is None and time.monotonic() - last_beat >= 1.0:
                last_beat = time.monotonic()
                self._heartbeat()


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="heli-autopilot", description="the autopilot process")
    ap.add_argument(
        "--scenario",
        default="paper",
        help="shipped name or TOML file: vehicle, gains, limits, "
        "and the initial boundaries (the trajectory comes over MAVLink unless --scenario-trajectory)",
    )
    ap.add_argument("--scenario-trajectory", action="store_true", help="also fly the scenario's trajectory")
    ap.add_argument("--controller", choices=registry.NAMES, help="the controller to fly (default: the scenario's)")
    ap.add_argument("--sysid", type=int, default=1)
    ap.add_argument("--rate", type=float, help="controller rate in Hz (default: the scenario's [run] control_rate_hz)")
    ap.add_argument("--state-gap", type=float, default=0.1, help="simulated seconds without state -> failsafe")
    ap.add_argument("--gcs-timeout", type=float, default=5.0, help="simulated seconds without GCS heartbeat")
    ap.add_argument("--gcs-sysid", type=int, default=GCS_SYSID,
                    help="the system id of the ground station whose HEARTBEAT the GCS-loss failsafe watches "
                    "(ArduPilot's SYSID_MYGCS; not the vehicle's own)")  # fmt: skip
    ap.add_argument("--origin", type=float, nargs=3, default=DEFAULT_ORIGIN, metavar=("LAT", "LON", "ALT"))
    ap.add_argument(
        "--mission-local-scale",
        type=float,
        default=0.0,
        choices=(0.0, 1e4, 1e7),
        help="MISSION_ITEM_INT local-frame x/y scale: 1e4 (the spec), 1e7 (MAVProxy, QGC) or "
        "0 = decide per upload (default)",
    )
    busmod.add_bus_arguments(ap)
    return ap


def main(argv=None) -> int:
    a = build_parser().parse_args(argv)
    try:
        sc = scenario_mod.load(a.scenario)
        gains = gains_mod.from_scenario(sc, controller=a.controller)
    except scenario_mod.ScenarioError as exc:
        print(f"heli-autopilot: {exc}", file=sys.stderr)
        return 2
    if a.gcs_sysid == a.sysid or not 1 <= a.gcs_sysid <= 255:
        print(
            f"heli-autopilot: --gcs-sysid {a.gcs_sysid}: a system id 1..255 other than the vehicle's", file=sys.stderr
        )
        return 2
    if a.rate is not None and not a.rate > 0:
        print("heli-autopilot: --rate must be positive", file=sys.stderr)
        return 2
    problems = gains_mod.discretisation_problems(gains, 1.0 / a.rate) if a.rate is not None else []
    if problems:  # the scenario's own rate was checked by gains.from_scenario; an override is checked here
        print(f"heli-autopilot: --rate {a.rate:g} Hz: " + "; ".join(problems), file=sys.stderr)
        return 2
    refs = refs_mod.References.from_table(refs_mod.reference_table(sc), has_trajectory=a.scenario_trajectory)
    if not a.scenario_trajectory:  # until a trajectory arrives, the trajectory rows hold the start point
        refs.table = refs.held_at(*sc.x0[0:3], sc.x0[8])
    config = busmod.config_from_args(a)
    with busmod.Bus(a.run_id, sysid=a.sysid, compid=AUTOPILOT_COMPID, name="autopilot", config=config) as bus:
        pilot = Autopilot(sc, bus, origin=tuple(a.origin), state_gap_s=a.state_gap, gcs_timeout_s=a.gcs_timeout,
                          rate_hz=a.rate, references=refs, local_scale=a.mission_local_scale, gains=gains,
                          gcs_sysid=a.gcs_sysid)  # fmt: skip
        try:
            pilot.run()
        except KeyboardInterrupt:
            pass
        bus.log(f"stopped after {pilot.steps} steps")
    return 0


if __name__ == "__main__":
    sys.exit(main())
