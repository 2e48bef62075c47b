"""The autopilot's control step of one frame, and the log of its internals: the part of the process's
per-state work that is about the law, not the wire.

:class:`ControlStep` (sans-IO): the references of the frame (the scenario's table, the held point in HOLD,
the mission's leg in MISSION; a switch between them blended over by :mod:`autopilot.services.transition`),
the law flown (:mod:`autopilot.plugins`), the failsafe on its output (a
non-finite or beyond-float32 output, or a user's controller that raised or overran: the last command is held
and the law restarts from the measured state at the next frame). A shipped controller is stepped through
its ``step`` like any other law (a shipped one hands its gains to the compiled code as a plain tuple:
:func:`autopilot.plugins.builtin_step`). Its effects (those of
:mod:`autopilot.services.events`) go to the process's ``emit`` as they arise, so they keep their order with
the state they describe (a HEARTBEAT says the failsafe state of its moment).

:class:`ControlLog`: HELI_CTRL_POS, HELI_CTRL_ATT (and a user's controller's HELI_CTRL_USER, all its signals in
one frame) into their batches for the log, after the answer went out: the law's output row is kept each step
and the two frames of a whole batch packed in one compiled call each when it goes out
(:class:`~helisitl.transport.batching.RowBatcher`).
"""

from __future__ import annotations

from helisitl.core.jit import entry
from helisitl.core.signal_eval import evaluate_references
from helisitl.core.wire_state import fits_float32, normalise_command
from helisitl.protocol import codec
from helisitl.protocol.array_frames import RowFrames
from helisitl.protocol.constants import HOLD, MISSION, SEVERITY_CRITICAL, SEVERITY_WARNING
from helisitl.transport.batching import RowBatcher

from .laws.controller import O_ATT_D, O_POS_D, O_THRUST, REF_LOW, REF_UP
from .services.events import HEARTBEAT_NOW, Status
from .services.transition import Transition


class ControlStep:
    """The law's step at each control frame. ``meas``, ``refs_now`` and ``controls`` are the process's arrays
    (read by its telemetry and its answer); ``started`` is False until the law has run from a measured state
    (and again after a fault or while inactive: the next step restarts it)."""

    def __init__(self, law, refs, ctrl_period_us: int, failsafes, quiet, monotonic, meas, refs_now, controls):
        self.law, self.refs, self.period_us = law, refs, ctrl_period_us
        self.failsafes, self.quiet, self._monotonic = failsafes, quiet, monotonic
        self.meas, self.refs_now, self.controls = meas, refs_now, controls
        self.started = False
        self.last_us = None  # the stamp of the last control step
        self.transition = Transition()  # the desired point kept continuous across mode switches
        # per step: the compiled entries for the law's own arrays (helisitl/core/jit.py entry: no typing a call)
        self._fits = entry(fits_float32, law.cmd)
        self._normalise = entry(normalise_command, law.cmd, 1.0, 1.0, controls)
        self._table = self._evaluate = None  # the reference table's (bound at its first step)

    def due(self, t_us: int) -> bool:
        return self.last_us is None or t_us - self.last_us >= self.period_us

    def idle(self) -> None:
        """Not flying: zero command, and the law starts afresh when flying begins."""
        self.controls[:] = 0.0
        self.started = False
        self.transition.reset()

    def step(self, t_us: int, gains, mode: int, hold_point, mission, emit) -> None:
        """One control step at ``t_us``; ``emit(effects)`` sends what it says."""
        first_dt = self.period_us * 1e-6  # = the in-process loop's controller dt
        dt = first_dt if self.last_us is None or not self.started else (t_us - self.last_us) * 1e-6
        table = self.refs.table
        if table is not self._table:  # (the table is updated in place: bound once)
            self._table, self._evaluate = table, entry(evaluate_references, table, 0.0, self.refs_now)
        self._evaluate(table, t_us * 1e-6, self.refs_now)
        r = self.refs_now
        if mode == HOLD:  # only the desired point is held: boundary updates apply in every mode
            r[0:4] = hold_point
        elif mode == MISSION:
            low, up = r[REF_LOW : REF_LOW + 3], r[REF_UP : REF_UP + 3]
            emit(mission.desired(t_us, self.meas, r, self.started, gains.spa_h_pos, low, up))
        # a switch of mode, or a hold taken again, keeps the desired point where it was and blends it over
        self.transition.apply(t_us, (mode, hold_point if mode == HOLD else None), r)
        law = self.law
        fault = law.step(t_us * 1e-6, self.meas, r, dt, not self.started, gains)
        self.last_us = t_us
        # late: this frame holds the last command (law.cmd unchanged), said once a quiet period
        if law.overrun and self.quiet.say(f"overrun of {law.reg.name}", self._monotonic()):
            emit([Status(f"controller {law.reg.name}: {law.overrun}", SEVERITY_WARNING)])
        was_fault = self.failsafes.ctrl_fault
        if fault is not None:  # a user's controller misbehaved: the same failsafe as a non-finite output
            self.failsafes.on_controller_output(t_us, False)
            if not was_fault:
                emit([Status(f"FAILSAFE {fault} at t={t_us / 1e6:.2f} s: holding command", SEVERITY_CRITICAL)])
            emit(self._fault(was_fault))
            return
        fits = self._fits(law.cmd) and self._fits(law.out)
        emit(self.failsafes.on_controller_output(t_us, fits))
        if not fits:
            emit(self._fault(was_fault))  # controls keep the last command that fitted
            return
        self._normalise(law.cmd, gains.thrust_fullscale, gains.torque_fullscale, self.controls)
        self.started = True

    def _fault(self, was_fault: bool) -> list:
        """Hold the last command, restart the law from the measured state at the next frame; the HEARTBEAT
        says CRITICAL at once (when the fault is new)."""
        self.started = False
        return [] if was_fault else [HEARTBEAT_NOW]


class ControlLog:
    """The control internals of each step into the log's batches (zenoh batching: nobody waits on them)."""

    def __init__(self, bus, law):
        self.law = law
        # the law's output row kept each step, its frames packed a batch at a time (compiled: RowBatcher)
        pos = RowFrames(bus.packer("HELI_CTRL_POS"), codec.ctrl_pos_index(O_POS_D, O_THRUST))
        att = RowFrames(bus.packer("HELI_CTRL_ATT"), codec.ctrl_att_index(O_ATT_D))
        rows = RowBatcher(((pos, bus.batcher("HELI_CTRL_POS")), (att, bus.batcher("HELI_CTRL_ATT"))),
                          len(law.out), bus.packer("HELI_CTRL_POS").next_seq)  # fmt: skip
        self._add_row = rows.add
        self.batches = (rows,)
        # a user's controller's published signals: one HELI_CTRL_USER per frame (all of them, with their names);
        # one frame, not one per signal: each frame moves the 8-bit sequence number the batches are bounded
        # by, and five a frame made every batch go out three times as often
        self._signals = codec.ctrl_user_names(law.reg.signals) if law.reg.signals else None
        if self._signals is not None:
            self._pack_signals, self._signal_batch = bus.packer("HELI_CTRL_USER"), bus.batcher("HELI_CTRL_USER")
            self.batches += (self._signal_batch,)

    def add(self, t_us: int) -> None:
        """HELI_CTRL_POS and HELI_CTRL_ATT (and HELI_CTRL_USER) of the control step at ``t_us``."""
        self._add_row(self.law.out, t_us)
        if self._signals is not None:
            values = codec.ctrl_user_values(t_us, self.law.signal_values, self._signals)
            self._signal_batch.add(self._pack_signals(values), t_us)
