"""``heli-autopilot``: the autopilot process, wiring: the bus in, the services and machines, the bus out.

What the vehicle does lives in sans-IO modules; this class feeds them and sends what they return:

- the control step (:mod:`autopilot.control_step`): per state (ODOMETRY from the simulator, one per control
  frame) the measurement through the same ``wire_state`` functions as the in-process loop and the law flown
  (:mod:`autopilot.plugins`: the compiled step of :mod:`autopilot.laws.controller`, or a user's controller
  guarded by the failsafe; its dt the frame period); HIL_ACTUATOR_CONTROLS back, echoing the state's
  ``time_usec``, on the private lockstep line the state came on: the local socket this process serves
  (:mod:`helisitl.transport.local_line`) once the simulator connected to it, else zenoh's
  (:func:`helisitl.transport.bus.lockstep_key`); this end of the exchange is
  :class:`helisitl.transport.lockstep.LockstepAnswerer`, its wall time per state to the answer and after it
  and its main thread's CPU per state go into the last log line; then HIL_ACTUATOR_CONTROLS, HELI_CTRL_POS
  and HELI_CTRL_ATT (and a user's controller's HELI_CTRL_USER) to the run's ``mav/`` keys, for the log, in
  batches of up to ``BATCH_SPAN_US`` of simulated time (:class:`helisitl.transport.bus.FrameBatcher`).
  Precompiled packers and a value reader: no message objects on the hot path.
- the modes (:mod:`autopilot.services.modes`), the mission being flown
  (:mod:`autopilot.services.mission_execution`) and the commands acting on both through
  :class:`autopilot.services.helm.Helm`; the failsafes (:mod:`autopilot.services.failsafes`) and the
  telemetry (:mod:`autopilot.services.telemetry`) in simulated time, its 4-20 Hz streams
  (:data:`PACKED_STREAMS`) packed from their fields by precompiled packers, each still a frame of its own
  on its key (the UDP bridge and the ground stations read one frame a sample of these).
- the services, one protocol (``handles``: the message names, ``handle(msg, now_us)``: the effects of
  :mod:`autopilot.services.events`, in order) and one dispatch table built from their ``handles``. They
  come on one subscription over all their names (:data:`SERVICE_NAMES`), so each sender's messages are
  handled in the order it sent them whatever their names (a MISSION_ACK closing a download, then the
  MISSION_COUNT of an upload), looked at every ``POLL_S`` of wall time, not every frame, for at most
  ``INPUT_BUDGET_S`` a look.

Authority: the state and the clock are taken from the simulator only (this system, component
``SIM_COMPID``: the subscriptions name it, and a SYSTEM_TIME from anyone else is counted and dropped); the
ground-station timer counts only the HEARTBEATs of the parameter SYSID_MYGCS (``--gcs-sysid`` is its start
value). A message a service cannot take is counted and reported, never the end of the process. Before the
first state, HEARTBEAT goes out once per wall second so ground stations find us; a STATUSTEXT longer than
one frame goes out in MAVLink 2 chunks (id, chunk_seq).
"""

from __future__ import annotations

import sys
import time

import numpy as np

from helisitl.core.jit import entry
from helisitl.core.signal_eval import evaluate_references
from helisitl.core.wire_state import ODOMETRY_FIELDS, normalise_command, odometry_to_state
from helisitl.protocol import codec
from helisitl.protocol.array_frames import ArrayPacker
from helisitl.protocol.constants import (
    AUTOPILOT_COMPID,
    GCS_SYSID,
    SEVERITY_CRITICAL,
    SEVERITY_INFO,
    SEVERITY_WARNING,
    SIM_COMPID,
)
from helisitl.transport import bus as busmod
from helisitl.transport.local_line import pin_main_thread
from helisitl.transport.lockstep import LockstepAnswerer

from . import link_watch, options, plugins
from .control_step import ControlLog, ControlStep
from .laws import gains as gains_mod
from .laws.controller import REF_SIZE, new_buffers
from .services import arming
from .services import mission as mission_protocol
from .services import reference_table as refs_mod
from .services.commands import CommandService
from .services.events import HEARTBEAT_NOW, QuietRefusals, Refusal, Refusals, Reply, Status, statustext_chunks
from .services.failsafes import Failsafes, GroundStationWatch
from .services.helm import Helm
from .services.mission_execution import MissionExecution, MissionService
from .services.modes import ModeMachine, Prospects
from .services.parameter_protocol import ParameterService
from .services.reference_updates import ReferenceService
from .services.telemetry import DEFAULT_ORIGIN, Streams, Telemetry, VehicleView
from .services.telemetry import heartbeat as heartbeat_reply
from .services.timesync import LinkTiming
from .user_parameters import UserParameters

# one subscription over every name a service handles, other processes' only (we send some ourselves:
# downloads, acks, TIMESYNC); each sender's messages are handled in the order it sent them
SERVICE_NAMES = (*MissionService.handles, *CommandService.handles, *ParameterService.handles,
                 *ReferenceService.handles, *GroundStationWatch.handles, *LinkTiming.handles)  # fmt: skip
# frames nobody waits on: zenoh may batch them (the lockstep answer and the service replies go express)
BATCHED_NAMES = ("ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT",
                 "VFR_HUD", "SYS_STATUS", "EXTENDED_SYS_STATE", "HOME_POSITION", "GPS_GLOBAL_ORIGIN",
                 "HELI_LINK_STATS")  # fmt: skip
# the streams at 4-20 Hz of simulated time: packed from their fields with precompiled packers (no message objects)
PACKED_STREAMS = ("ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "VFR_HUD")
POLL_S = 0.002  # wall seconds between looks at the service subscription while states stream in
INPUT_BUDGET_S = 0.005  # wall seconds of service messages per look at most (poll_inputs)
INPUT_CAPACITY = 1 << 14  # service messages queued at most (a flood beyond is dropped by the bus and counted)
REFUSAL_QUIET_S = 1.0  # wall seconds in which the same refusal is said once (a flood of refused commands)


class Autopilot:
    def __init__(self, sc, bus, *, origin=DEFAULT_ORIGIN, state_gap_s=0.1, gcs_timeout_s=5.0, rate_hz=None,
                 references: refs_mod.References | None = None, local_scale: float = 0.0, gains=None,
                 gcs_sysid: int = GCS_SYSID, controller: str | None = None,
                 controller_budget_s: float | None = None):  # fmt: skip
        # sc: the parsed scenario (helisitl.core.scenario.ScenarioData); gains built from it unless given
        self.sc, self.bus = sc, bus
        self.parameters = ParameterService(gains_mod.from_scenario(sc) if gains is None else gains,
                                           gcs_sysid=gcs_sysid, own_sysid=bus.sysid)  # fmt: skip
        # the law flown (autopilot.plugins): a shipped controller or a user's, guarded (a step late for its
        # budget, by default the control period, holds the last command); a user's parameters are PARAM_*
        # beside the gains
        name = controller or sc.controller_name
        self.law = plugins.new_law(name, sc.controller.get(name), gains=self.gains, budget_s=controller_budget_s,
                                   hold_overruns=True)  # fmt: skip
        if isinstance(self.law, plugins.PluginLaw):
            self.parameters = UserParameters(self.parameters, self.law)
        self.origin = origin
        self.failsafes = Failsafes(int(state_gap_s * 1e6), int(gcs_timeout_s * 1e6), gcs_sysid=gcs_sysid,
                                   own_sysid=bus.sysid)  # fmt: skip
        self.simulator = (bus.sysid, SIM_COMPID)  # the only source of the state and the clock
        self.refusals = Refusals()
        self.input_errors = 0  # messages a service raised on (counted and reported, never fatal)
        self._text_id = 0  # STATUSTEXT id of the last chunked text
        self.quiet = QuietRefusals(REFUSAL_QUIET_S)
        self.ctrl_period_us = sc.control_dt_us if rate_hz is None else int(round(1e6 / rate_hz))
        # one state per control frame paces telemetry: no stream can go faster
        self.telemetry = Telemetry(origin, min_interval_us=self.ctrl_period_us)
        self.parameters.control_dt_s = self.ctrl_period_us * 1e-6  # PARAM_SET keeps the filters stable at it
        self.refs = references or refs_mod.References.from_table(refs_mod.reference_table(sc))
        self.references = ReferenceService(self.refs)
        self.modes = ModeMachine()
        # the per-frame messages: a value reader and precompiled packers (no message objects)
        sim_source = f"{self.simulator[0]}/{self.simulator[1]}"
        # the lockstep states: on zenoh, and on a local socket too, which the simulator may choose (--line)
        self.odometry = bus.subscribe_values("ODOMETRY", capacity=1 << 14, lockstep=True, source=sim_source,
                                             serve_local=True)  # fmt: skip
        self._answer_batch = bus.batcher("HIL_ACTUATOR_CONTROLS")
        # the answering end of the lockstep: one answer per state, the same frame again for a re-sent one
        answer_line = bus.lockstep_publisher("HIL_ACTUATOR_CONTROLS")
        self._answer_frame = ArrayPacker(bus.packer("HIL_ACTUATOR_CONTROLS"))  # refilled each answer (compiled)
        self.lockstep = LockstepAnswerer(self._answer_frame.pack, answer_line, self._answer_batch.add)
        self._lockstep_answer = self.lockstep.answer  # the per-frame call, bound
        self.control_log = ControlLog(bus, self.law)  # the control internals, for the log (after the answer)
        self._batches = (self._answer_batch, *self.control_log.batches)
        self.clock = bus.subscribe(f"{sim_source}/mav/SYSTEM_TIME", capacity=1 << 14)
        # every service message on one subscription: each sender's in the order it sent them
        self.inputs = bus.subscribe("*", names=SERVICE_NAMES, remote_only=True, capacity=INPUT_CAPACITY)
        self.missions = mission_protocol.MissionServer(origin, envelope=lambda: self.refs.position_envelope(
            self.sim_now_us), local_scale=local_scale)  # fmt: skip
        self.mission = MissionExecution(self.missions, self.modes, self._resume_point, self._prospects)
        self.helm = Helm(self.modes, self.mission, self._prospects, self._readiness)
        self.commands = CommandService(self.helm, Streams(self.telemetry, self._snapshot), sysid=bus.sysid)
        self.mission_service = MissionService(self.missions, self.mission, time.monotonic)
        self.services = (self.commands, self.parameters, self.references, self.mission_service, LinkTiming(),
                         GroundStationWatch(self.failsafes, self.refusals, time.monotonic))  # fmt: skip
        self.dispatch = {name: service for service in self.services for name in service.handles}
        self.refs_now = np.empty(REF_SIZE)
        self.fields = np.empty(ODOMETRY_FIELDS)
        self._decoded = np.empty(ODOMETRY_FIELDS)  # on_state's decoded fields
        self.meas = np.zeros(12)
        self.controls = np.zeros(16)
        self.control = ControlStep(self.law, self.refs, self.ctrl_period_us, self.failsafes, self.quiet,
                                   time.monotonic, self.meas, self.refs_now, self.controls)  # fmt: skip
        self.last_state_us = None
        self.sim_now_us = 0
        self.steps = 0
        self.states_taken, self.to_answer_s, self.after_answer_s = 0, 0.0, 0.0  # _take_state's timing
        self._cpu0 = time.thread_time()  # the main thread's CPU at the first state
        self._answered_at = 0.0
        bus.batched.update(BATCHED_NAMES)
        self._packed = {name: (bus.packer(name, by_fields=True), bus.frame_publisher(name)) for name in PACKED_STREAMS}
        self._warm_up()

    def _warm_up(self) -> None:
        """Load the compiled functions now (from numba's cache), not on the first state of a run."""
        state, cmd, out, work = new_buffers()
        fields = np.zeros(ODOMETRY_FIELDS)
        fields[3] = 1.0
        self._to_state = entry(odometry_to_state, fields, self.meas)  # (per state: its compiled entry, untyped)
        self._to_state(fields, self.meas)
        evaluate_references(self.refs.table, 0.0, self.refs_now)
        plugins.builtin_step(self.meas, self.refs_now, tuple(self.gains), state, self.sc.dt, True, cmd, out, work)
        if isinstance(self.law, plugins.PluginLaw):  # a user's: restarted at arming
            self.law.warm_up(self.gains, self.sc.dt)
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

    refusals_unsaid = property(lambda self: self.quiet.unsaid)
    # the mode machine's state, as the process's (tests and tools read and set it here)
    armed = property(lambda self: self.modes.armed, lambda self, v: setattr(self.modes, "armed", v))
    mode = property(lambda self: self.modes.mode, lambda self, v: setattr(self.modes, "mode", v))
    hold_point = property(lambda self: self.modes.hold_point)
    mission_seq = property(lambda self: self.mission.seq, lambda self, v: setattr(self.mission, "seq", v))
    started = property(lambda self: self.control.started)  # the law ran from a measured state

    # -- what the machines ask of the process -----------------------------------------------
    def _here(self) -> tuple[float, float, float, float]:
        m = self.meas
        return (m[0], m[1], m[2], m[8])

    def _prospects(self) -> Prospects:
        return Prospects(self.refs.has_trajectory, bool(self.missions.legs), self._here())

    def _readiness(self) -> arming.Readiness:
        return arming.Readiness(self._active(), self.state_lost, self.ctrl_fault, self.telemetry.state_finite)

    def _resume_point(self):
        """Where a mission (re)started in flight begins: the last step's desired point, so it does not jump."""
        r = self.refs_now
        return ((r[0], r[1], r[2]), r[3]) if self.started else None

    def _snapshot(self):
        return self.sim_now_us, self.meas, self.controls, self._view()

    # -- helpers ------------------------------------------------------------------------
    def emit(self, effects) -> None:
        """A service's output, in order: messages sent, texts said, refusals said once a while, the HEARTBEAT."""
        for e in effects:
            if isinstance(e, Reply):
                packed = self._packed.get(e.name)
                if packed is None:
                    self._publish(getattr(self.bus.mav, e.name.lower() + "_encode")(**e.fields))
                else:
                    self._put_packed(*packed, e.fields)
            elif isinstance(e, Status):
                self.status(e.text, e.severity)
            elif isinstance(e, Refusal):
                self.refuse(e.text)
            elif e is HEARTBEAT_NOW:
                self._heartbeat()

    def _publish(self, msg) -> None:
        """A service frame; the log batches go first once it is far ahead of them in sequence numbers (the
        recorder counts loss from the 8-bit numbers: a reply burst would read as thousands lost)."""
        seq = self.bus.publish(msg)[4]
        for batch in self._batches:
            batch.bound(seq)

    def _put_packed(self, pack, put, fields) -> None:
        """A streamed frame packed from its fields (the bytes pymavlink's encoder gives), bounding the batches
        as :meth:`_publish` does."""
        frame = pack(fields)
        put(frame)
        seq = frame[4]
        for batch in self._batches:
            batch.bound(seq)

    def refuse(self, text: str) -> None:
        if self.quiet.say(text, time.monotonic()):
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
        # timed before the put: on one CPU the put may hand the CPU to the simulator it wakes
        self._answered_at = time.perf_counter()
        values = self._answer_frame.values
        codec.actuator_controls_into(values, t_us, self.controls, self.armed)
        self._lockstep_answer(t_us, values)

    def _take_state(self, values) -> None:
        """A state from the line, its work timed: until the answer went out (what the simulator waits for)
        and after it (what the pair's CPU still spends on the frame): :meth:`work_report`."""
        t_in = time.perf_counter()
        if not self.states_taken:
            self._cpu0 = time.thread_time()
        self._answered_at = t_in
        self.on_state_values(values[codec.ODOMETRY_STAMP], values[codec.ODOMETRY_STATE])
        self.to_answer_s += self._answered_at - t_in
        self.after_answer_s += time.perf_counter() - self._answered_at
        self.states_taken += 1

    def work_report(self) -> str:
        """Wall time per state taken, to the answer and after it (us)."""
        n = max(self.states_taken, 1)
        cpu = time.thread_time() - self._cpu0  # the main thread's since the first state: the loop, the line, zenoh
        return (f"per state {1e6 * self.to_answer_s / n:.1f} us to the answer, {1e6 * self.after_answer_s / n:.1f} us "
                f"after it, {1e6 * cpu / n:.1f} us CPU")  # fmt: skip

    @property
    def last_answer_us(self) -> int:
        """The stamp of the last answer sent (-1 before the first)."""
        return self.lockstep.last_us

    def line_report(self) -> str:
        """The local line's refused connections, for the last log line ('' when there were none)."""
        server = self.bus.local_server
        if server is None or not server.refused:
            return ""
        return f"; local line: {server.refused} connections refused ({server.listener.last_refusal})"

    @property
    def stale_states(self) -> int:
        """States older than the last one (reordered or duplicated samples), never stepped."""
        return self.lockstep.stale

    def _active(self) -> bool:
        return self.modes.active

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
        self.emit(self.failsafes.on_state(t_us, self.last_state_us))  # a gap in the stamps is a loss too
        self.fields[:] = fields
        self._to_state(self.fields, self.meas)
        if self.refs.activate(t_us):
            self.status(f"references updated at t={t_us / 1e6:.2f} s")
        due = False
        if self._active():
            due = self.control.due(t_us)
            if due:
                self.control.step(t_us, self.gains, self.modes.mode, self.modes.hold_point, self.mission, self.emit)
        else:
            self.control.idle()
        self._answer(t_us)
        if due:  # after the answer: the simulator waits for that one only
            self.control_log.add(t_us)
        self.last_state_us = t_us
        self.steps += 1
        self._telemetry(t_us)
        self._check_gcs(t_us)

    def flush_batches(self) -> None:
        for batch in self._batches:
            batch.flush()

    def on_clock(self, msg) -> None:
        """SYSTEM_TIME: the simulator's clock goes on even when states stop (state-loss failsafe).
        From anyone else (a ground station's Unix time) it is counted and dropped."""
        sender = (msg.get_srcSystem(), msg.get_srcComponent())
        if sender != self.simulator:
            self.emit(self.refusals.refuse("SYSTEM_TIME", sender, "the clock comes from the simulator only"))
            return
        t_us = msg.time_unix_usec
        self.sim_now_us = max(self.sim_now_us, t_us)
        holding, statuses = self.failsafes.on_clock(t_us, self.last_state_us)
        if statuses:
            self.emit(statuses)
            self._heartbeat()
        if holding and t_us > self.last_answer_us:
            self._answer(t_us)  # hold the last safe command; lets a lockstep simulator go on

    def _check_gcs(self, t_us: int) -> None:
        # a ground station beats in wall time, the plant runs in simulated time: lost only when both
        # clocks say so (a lockstep run at 10x sees 10 simulated s between 1 Hz heartbeats)
        if self.failsafes.gcs_lost(t_us, time.monotonic()):
            self.emit(self.modes.ground_station_lost(self._here()).effects)

    # -- telemetry ----------------------------------------------------------------------
    def _heartbeat(self) -> None:
        self.emit([heartbeat_reply(self.mode, self.armed, self.state_lost, self.ctrl_fault)])

    def _view(self) -> VehicleView:
        return VehicleView(self.mode, self.armed, self.state_lost, self._active(), self.mission.current,
                           self.odometry.counters, self.ctrl_fault)  # fmt: skip

    def _telemetry(self, t_us: int) -> None:
        telemetry = self.telemetry
        if not telemetry.reports and t_us < telemetry.next_due_us:
            return  # most states: no stream due (they go at most at 50 Hz of simulated time)
        if telemetry.reports:
            self.emit(telemetry.take_reports())
        # per frame: the view's fields read directly (tick builds its own view; no second one per frame)
        modes, failsafes = self.modes, self.failsafes
        replies = self.telemetry.tick(t_us, self.meas, self.controls, mode=modes.mode, armed=modes.armed,
                                      state_lost=failsafes.state_lost, active=modes.active,
                                      mission_current=self.mission.current, link=self.odometry.counters,
                                      ctrl_fault=failsafes.ctrl_fault)  # fmt: skip
        if replies:
            self.emit(replies)

    # -- services -----------------------------------------------------------------------
    def _for_me(self, msg) -> bool:
        target = getattr(msg, "target_system", 0)
        return target in (0, self.bus.sysid)

    def on_input(self, msg) -> None:
        """One service message; whatever a service raises on it is counted and reported, not fatal."""
        try:
            self._dispatch(msg)
        except Exception as exc:  # noqa: BLE001 - no field value from the wire may kill the autopilot
            self.input_errors += 1
            if self.input_errors <= 10:
                self.status(f"{msg.get_type()} dropped: {type(exc).__name__}: {exc}", SEVERITY_WARNING)

    def _dispatch(self, msg) -> None:
        service = self.dispatch.get(msg.get_type())
        if service is None or (getattr(service, "addressed", True) and not self._for_me(msg)):
            return
        self.emit(service.handle(msg, self.sim_now_us))
        if service is self.parameters:  # SYSID_MYGCS may have changed
            self.failsafes.gcs_sysid = self.parameters.gcs_sysid

    # -- the loop -----------------------------------------------------------------------
    def poll_inputs(self) -> None:
        """The service subscription, in arrival order, for at most INPUT_BUDGET_S of wall time: a flood of
        requests is served a slice at a time (the rest waits for the next look) and never holds up the
        lockstep (under a hostile burst on a loaded machine one unbounded look at 19 x 64 refusals took
        over 5 s, and the simulator gave up waiting for its answer)."""
        msg = self.inputs.try_recv()
        if msg is not None:  # (most looks find nothing: then no clock is read for the budget)
            deadline = time.monotonic() + INPUT_BUDGET_S
            while msg is not None:
                self.on_input(msg)
                if time.monotonic() >= deadline:
                    break
                msg = self.inputs.try_recv()
        self._take_clock()
        if self.missions.upload is not None:  # the mission protocol's timers run only while an upload is open
            self.emit(self.mission_service.tick())

    def _take_clock(self) -> None:
        """The simulator's SYSTEM_TIMEs that came since the last look (most looks: none)."""
        clock = self.clock
        while (tick := clock.try_recv()) is not None:
            self.on_clock(tick)

    def run(self, stop=lambda: False) -> None:
        last_beat = next_poll = 0.0
        while not stop():
            msg = self.odometry.wait(0.02)  # blocks inside zenoh: one hand-off per state
            if msg is not None:
                self._take_clock()  # the clock before the state it precedes: a gap shows
                self._take_state(msg)
                for _ in range(50):  # keep up with the lockstep stream, poll services in between
                    nxt = self.odometry.try_recv_more()
                    if nxt is None:
                        break
                    self._take_state(nxt)
            else:  # no state for 20 ms of wall time: what is gathered for the log goes out now
                self.flush_batches()
            # services every POLL_S of wall time, not every frame
            if msg is None or time.monotonic() >= next_poll:
                next_poll = time.monotonic() + POLL_S
                self.poll_inputs()
            if self.last_state_us is None and time.monotonic() - last_beat >= 1.0:
                last_beat = time.monotonic()
                self._heartbeat()


def main(argv=None) -> int:
    a = options.build_parser().parse_args(argv)
    try:
        sc, gains, refs = options.resolve(a)
    except options.UsageError as exc:
        print(f"heli-autopilot: {exc}", file=sys.stderr)
        return 2
    config = busmod.config_from_args(a)
    with busmod.Bus(a.run_id, sysid=a.sysid, compid=AUTOPILOT_COMPID, name="autopilot", config=config) as bus:
        pilot = Autopilot(sc, bus, origin=tuple(a.origin), state_gap_s=a.state_gap, gcs_timeout_s=a.gcs_timeout,
                          rate_hz=a.rate, references=refs, local_scale=a.mission_local_scale, gains=gains,
                          gcs_sysid=a.gcs_sysid, controller=a.controller,
                          controller_budget_s=a.controller_budget and a.controller_budget * 1e-3)  # fmt: skip
        pin_main_thread()  # the sessions are open: their threads stay off the pair's CPU
        try:
            pilot.run(stop=link_watch.stop_of(a.link_timeout, pilot, f"{a.sysid}/{SIM_COMPID}"))
        except KeyboardInterrupt:
            pass
        except link_watch.LinkLost as exc:  # across hosts: nothing else would end this process
            return link_watch.report(exc, bus)
        faults = ", ".join(f"{n} {kind}" for kind, n in sorted(pilot.law.faults.items()))
        bus.log(f"stopped after {pilot.steps} steps; {pilot.work_report()}"
                + (f"; controller faults: {faults}" if faults else "") + pilot.line_report())  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
