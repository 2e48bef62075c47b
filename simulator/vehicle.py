"""One vehicle's side of the lockstep: :class:`Simulator` (its plant, noise stream, lockstep line and counters).

``heli-sim`` (:mod:`simulator.process`, whose docstring says how a vehicle behaves: lockstep, the line, lost
samples, real time, fault injection, authority) flies one; :mod:`simulator.world` several on one clock. Both
through the one frame loop, :func:`simulator.frame_loop.fly` (one vehicle is a world of one), which calls the
per-frame API here: :meth:`Simulator.begin`, ``housekeeping``, ``send_state``, ``take_answer``, ``advance``,
``publish_rates``, ``summarise``, ``flush``.
"""

from __future__ import annotations

import logging
import math
import sys
import time

import numpy as np
import zenoh

from helisitl.core.jit import entry, njit
from helisitl.core.wire_state import ODOMETRY_FIELDS, denormalise_command, round_float32, state_to_odometry
from helisitl.protocol import codec
from helisitl.protocol.array_frames import ArrayPacker, RowFrames
from helisitl.protocol.constants import (
    AUTOPILOT_COMPID,
    HEARTBEAT_PERIOD_US,
    MAV_AUTOPILOT_INVALID,
    MAV_STATE_ACTIVE,
    MAV_TYPE_GENERIC,
    SYSTEM_TIME_PERIOD_US,
)
from helisitl.transport import bus as busmod
from helisitl.transport.batching import RowBatcher
from helisitl.transport.lockstep import LockstepRequester

from . import params as params_mod
from .dynamics import STATE_SIZE, step_into, truth_into
from .dynamics import lost as vehicle_lost
from .frame_loop import SilentAutopilot, VehicleLost, fly
from .pacing import CATCH_UP_S, RTF_WINDOW_S  # noqa: F401 - the pacing's constants, also here

NOISE_BLOCK = 4096
LINE_LINK_MIN_S = 10.0  # wall seconds the lockstep line gets to link once the autopilot beats
FOREIGN_CAPACITY = 1024  # actuator frames of any sender held between two counts (a flood beyond is undercounted)


class NoiseStream:
    """Rows of ``default_rng(seed).standard_normal((n, 6))``, drawn a block at a time."""

    def __init__(self, seed: int):
        self.rng = np.random.default_rng(seed)
        self.block = self.rng.standard_normal((NOISE_BLOCK, 6))
        self.i = 0

    def next(self) -> np.ndarray:
        if self.i == NOISE_BLOCK:
            self.block, self.i = self.rng.standard_normal((NOISE_BLOCK, 6)), 0
        self.i += 1
        return self.block[self.i - 1]

    def take(self, n: int) -> tuple[np.ndarray, int, int]:
        """(block, first row, rows) of the next at most ``n`` rows, all in one block."""
        if self.i == NOISE_BLOCK:
            self.block, self.i = self.rng.standard_normal((NOISE_BLOCK, 6)), 0
        first, rows = self.i, min(n, NOISE_BLOCK - self.i)
        self.i += rows
        return self.block, first, rows


@njit
def hold_command(x, cmd, k0, n, dt_us, draws, row0, plant, x_next):
    """Plant steps k0..k0+n-1 holding ``cmd``, step k with noise row ``row0 + k - k0``; ``x`` in place.
    Returns ``n``, or minus the steps taken when the vehicle is lost after the last of them."""
    dt = dt_us * 1e-6
    for i in range(n):
        step_into(x, cmd, ((k0 + i) * dt_us) * 1e-6, dt, draws[row0 + i], plant, x_next)
        x[:] = x_next
        if vehicle_lost(x):
            return -(i + 1)
    return n


@njit
def advance_frame(x, cmd, t, plant, truth, with_truth, k0, n, dt_us, draws, row0, x_next, fields):
    """The frame's compiled work after its answer, in one call (each call from Python unboxes ``plant``, a
    few us): the truth at (state, command) into ``truth`` when ``with_truth``, the plant steps of
    :func:`hold_command`, then the ODOMETRY fields of the state reached (float32-rounded), those of the next
    frame's state. Returns what :func:`hold_command` returns."""
    if with_truth:
        truth_into(x, cmd, t, plant, truth)
    done = hold_command(x, cmd, k0, n, dt_us, draws, row0, plant, x_next)
    state_to_odometry(x, fields)
    round_float32(fields)
    return done


class Simulator:
    """``sc``: the parsed scenario (:class:`helisitl.core.scenario.ScenarioData`); the plant's
    parameters are built from it unless ``plant`` is given."""

    def __init__(
        self,
        sc,
        seed: int,
        bus,
        *,
        speed: float | None = None,
        resend_s: float = 0.5,
        max_silent: int = 10,
        drop_state: tuple[float, float] | None = None,
        deadline_s: float | None = None,
        plant=None,
    ):
        self.sc, self.bus, self.speed = sc, bus, speed
        self.plant = params_mod.from_scenario(sc) if plant is None else plant
        self.resend_s, self.max_silent = resend_s, max_silent
        self.deadline_s = deadline_s
        for name in ("HEARTBEAT", "NAMED_VALUE_FLOAT", "NAMED_VALUE_INT"):
            bus.batched.add(name)  # nobody waits on these: zenoh may batch them
        self.drop_us = None if drop_state is None else (int(drop_state[0] * 1e6), int(drop_state[1] * 1e6))
        # the per-frame messages go through precompiled packers and a value reader (no message objects)
        own_autopilot = f"{bus.sysid}/{AUTOPILOT_COMPID}"
        self._own_autopilot = own_autopilot
        self.lockstep = None  # the lockstep line's requesting end: opened once the autopilot is there (_open_line)
        # every sender's commands, looked at only to count the others' (nothing from here is applied)
        self._any_controls = bus.subscribe_frames("HIL_ACTUATOR_CONTROLS", capacity=FOREIGN_CAPACITY, lossy=True)
        # the senders whose commands are no foreign ones: our autopilot (and, in a world, the others' own)
        self.known_controls = {bus.key("HIL_ACTUATOR_CONTROLS", bus.sysid, AUTOPILOT_COMPID)}
        # the per-frame frames packed from arrays refilled each frame (compiled: helisitl/protocol/array_frames.py)
        self._state_frame = ArrayPacker(bus.packer("ODOMETRY"))
        self._state_frame.values[:] = codec.odometry_values(0, np.zeros(ODOMETRY_FIELDS))  # (the constant fields)
        self._pack_clock, self._put_clock = bus.packer("SYSTEM_TIME"), bus.frame_publisher("SYSTEM_TIME")
        self._state_batch = bus.batcher("ODOMETRY")
        self._truth_batch = bus.batcher("HELI_SIM_TRUTH")  # the truth row kept each frame, packed a batch at a time
        self._truth_rows = RowBatcher(((RowFrames(bus.packer("HELI_SIM_TRUTH"), codec.SIM_TRUTH_INDEX),
                                        self._truth_batch),), 12, bus.packer("HELI_SIM_TRUTH").next_seq)  # fmt: skip
        self.x = sc.x0.copy()
        self.x_next = np.empty(STATE_SIZE)
        self.fields = np.empty(ODOMETRY_FIELDS)
        self.truth = np.empty(12)
        self.cmd = np.zeros(4)
        self._controls = np.zeros(4)
        self._denormalise = entry(denormalise_command, self._controls, 1.0, 1.0, self.cmd)  # (per frame: untyped)
        self.noise = NoiseStream(seed)
        self.counters = {"steps": 0, "frames": 0, "resends": 0, "stale": 0, "held": 0, "withheld": 0, "bad_commands": 0}
        self.counters["foreign_commands"] = 0  # actuator commands from anyone but our autopilot, dropped
        self.wait_s = 0.0  # wall time spent waiting for commands (the command-response round trips)
        self.next_system_time_us = 0
        self.next_heartbeat_us = 0
        # load the compiled functions now (numba's cache), not during the first steps of the run
        step_into(self.x, self.cmd, 0.0, sc.dt, np.zeros(6), self.plant, self.x_next)
        hold_command(self.x.copy(), self.cmd, 0, 1, sc.dt_us, np.zeros((1, 6)), 0, self.plant, self.x_next)
        truth_into(self.x, self.cmd, 0.0, self.plant, self.truth)
        # the frame's call by its compiled entry for the loop's own buffers (no typing of the plant's tuple a call)
        self._advance_frame = entry(advance_frame, self.x, self.cmd, 0.0, self.plant, self.truth, True, 0, 1,
                                    int(sc.dt_us), self.noise.block, 0, self.x_next, self.fields)  # fmt: skip
        self._advance_frame(self.x.copy(), self.cmd, 0.0, self.plant, np.empty(12), True, 0, 1, sc.dt_us,
                            np.zeros((1, 6)), 0, self.x_next, np.empty(ODOMETRY_FIELDS))  # fmt: skip
        state_to_odometry(self.x, self.fields)
        round_float32(self.fields)

    # -- the per-frame API of the frame loop (simulator.frame_loop) ---------------------------------------
    def begin(self) -> None:
        """Before the first frame: the lockstep line (already, unless the autopilot was not waited for) and
        the first frame's ODOMETRY fields (each frame's advance gives the next one's)."""
        self._open_line()
        state_to_odometry(self.x, self.fields)
        round_float32(self.fields)
        self.counters["wall_s"] = 0.0

    def send_state(self, t_us: int) -> float | None:
        """Publish the state of this step (the lockstep re-sends it if need be: the same frame, so the log
        has each state once); the wall time it went out (taken before the put: it may wake the autopilot,
        which may run first), None when fault injection withholds it."""
        sent = time.monotonic()
        dropped = self.drop_us is not None and self.drop_us[0] <= t_us < self.drop_us[1]
        if dropped:  # the clock instead, every frame (wire order: time_unix_usec, time_boot_ms)
            self._put_clock(self._pack_clock((t_us, t_us // 1000)))
            return None
        codec.odometry_into(self._state_frame.values, t_us, self.fields)
        frame = self._state_frame.pack()
        self._send_state(frame)
        self._state_batch.add(frame, t_us)
        return sent

    def take_answer(self, t_us: int, sent: float | None) -> None:
        """Wait for the autopilot's answer to the state sent at wall time ``sent`` and fly it; without a state
        (``sent`` None) or with none in time (``--deadline``), the last command stays."""
        if sent is None:
            self.counters["withheld"] += 1  # no state went out: nothing to answer, the command is held
            return
        waited = time.monotonic()
        command = self._await_answer(t_us, sent)
        if command is not None:
            self._apply(command)
        self.wait_s += time.monotonic() - waited

    def flush(self) -> None:
        """The log batches of the last frames (or of those up to the loss of the vehicle)."""
        self._state_batch.flush()
        self._truth_batch.flush()

    def housekeeping(self, t_us: int) -> bool:
        """SYSTEM_TIME and HEARTBEAT at the first frame at or after their period; True on a new second."""
        if t_us >= self.next_system_time_us:
            self.next_system_time_us = (t_us // SYSTEM_TIME_PERIOD_US + 1) * SYSTEM_TIME_PERIOD_US
            self._put_clock(self._pack_clock((t_us, t_us // 1000)))  # wire order: time_unix_usec, time_boot_ms
            self.count_foreign_commands()
        if t_us >= self.next_heartbeat_us:
            self.next_heartbeat_us = (t_us // HEARTBEAT_PERIOD_US + 1) * HEARTBEAT_PERIOD_US
            self.bus.publish(self.bus.mav.heartbeat_encode(MAV_TYPE_GENERIC, MAV_AUTOPILOT_INVALID, 0, 0,
                                                           MAV_STATE_ACTIVE))  # fmt: skip
            return True
        return False

    def count_foreign_commands(self) -> int:
        """Count (and log the first of) the actuator commands other senders published since the last look."""
        foreign = [key for key, _ in self._any_controls.drain_raw() if key not in self.known_controls]
        if foreign and not self.counters["foreign_commands"]:
            self.bus.log(f"dropping HIL_ACTUATOR_CONTROLS from {foreign[0]}: not this vehicle's autopilot", 30)
        self.counters["foreign_commands"] += len(foreign)
        return len(foreign)

    def _apply(self, values) -> None:
        """HIL_ACTUATOR_CONTROLS values (wire order: time_usec, flags, controls[16], mode)."""
        a = self.sc.actuators
        controls = values[codec.COMMAND_CONTROLS]
        if not math.isfinite(sum(controls)):  # inf, -inf or nan anywhere (float64: no finite float32 overflows)
            self.counters["bad_commands"] += 1  # the wire may carry anything: never fly a NaN
            return
        self._controls[:] = controls
        self._denormalise(self._controls, a["thrust_fullscale"], a["torque_fullscale"], self.cmd)

    def link(self) -> str:
        """The lockstep line to the autopilot, in words: 'the zenoh line to the autopilot 1/1 via tcp/...'."""
        line = self.bus.line_used or "zenoh"
        via = f" via {', '.join(self.bus.config.connect)}" if line == "zenoh" and self.bus.config.connect else ""
        return f"the {line} line to the autopilot {self._own_autopilot}{via}"

    def _silent(self, t_us: int, silent_s: float) -> SilentAutopilot:
        return SilentAutopilot(f"no actuator command for t = {t_us / 1e6:.3f} s after {silent_s:.2f} s of re-sending "
                               f"on {self.link()}: the link is down or the autopilot stopped (is heli-autopilot "
                               f"running on run id {self.bus.run_id!r}?)")  # fmt: skip

    def _quiet(self, t_us: int, silent_s: float, back: bool) -> None:
        """Say a silence of the autopilot (simulated time stands still at ``t_us``) and its end."""
        if back:
            text = (f"the autopilot answered again after {silent_s:.2f} s on {self.link()}: resuming at "
                    f"t = {t_us / 1e6:.3f} s")  # fmt: skip
        else:
            give_up = self.max_silent * self.resend_s
            text = (f"waiting at t = {t_us / 1e6:.3f} s: no answer for {silent_s:.2f} s on {self.link()}; simulated "
                    f"time stands still, re-sending until {give_up:.1f} s of silence")  # fmt: skip
        print(f"heli-sim: {text}", file=sys.stderr, flush=True)
        try:
            self.bus.log(text, logging.WARNING)
        except zenoh.ZError:  # the session is closing
            pass

    def closed_error(self, t_us: int) -> SilentAutopilot:
        return SilentAutopilot(f"no actuator command for t = {t_us / 1e6:.3f} s: the autopilot closed the local "
                               f"lockstep line (it exited or died; run id {self.bus.run_id!r})")  # fmt: skip

    def _open_line(self) -> None:
        """The lockstep line's subscription and publisher. Opened after the autopilot's HEARTBEAT came (our
        main session then links with its), so that the line's session finds the autopilot's line announced
        and connects to it explicitly (helisitl.transport.lockstep: a link left to gossip may never form)."""
        if self.lockstep is None:
            answers = self.bus.subscribe_values("HIL_ACTUATOR_CONTROLS", lockstep=True, source=self._own_autopilot)
            self.lockstep = line = LockstepRequester(
                self.bus.lockstep_publisher("ODOMETRY"), answers, self.counters, stamp=codec.COMMAND_STAMP,
                resend_s=self.resend_s, max_silent=self.max_silent, deadline_s=self.deadline_s,
                silent_error=self._silent, on_quiet=self._quiet)  # fmt: skip
            self._send_state, self._await_answer = line.send, line.await_answer  # the per-frame calls, bound

    def wait_for_autopilot(self, timeout_s: float) -> None:
        """Start only once the autopilot beats (it does so after loading its compiled code)."""
        beats = self.bus.subscribe(f"{self.bus.sysid}/{AUTOPILOT_COMPID}/mav/HEARTBEAT")
        deadline = time.monotonic() + timeout_s
        try:
            while time.monotonic() < deadline:
                if beats.recv(timeout=0.5) is not None:
                    break
            else:
                raise SilentAutopilot(
                    f"no autopilot HEARTBEAT (system {self.bus.sysid}, component {AUTOPILOT_COMPID}) within "
                    f"{timeout_s} s on run id {self.bus.run_id!r}"
                )
        finally:
            beats.close()
        try:  # the local line when the autopilot serves one on this host (--line)
            self.bus.connect_local_line(self._own_autopilot)
        except busmod.LocalLineUnavailable as exc:
            raise SilentAutopilot(str(exc)) from None
        # its lockstep line links a little after its main session: the first state must not go nowhere
        self.bus.open_line_to_peer()  # (within LINE_ANNOUNCED_S: then gossip alone, as a peer on the main session)
        self._open_line()
        if not self.bus.wait_for_lockstep_peer("ODOMETRY", max(deadline - time.monotonic(), LINE_LINK_MIN_S)):
            raise SilentAutopilot(
                f"the autopilot beats but its lockstep line did not link within {timeout_s} s (run id "
                f"{self.bus.run_id!r}; --no-lockstep-lowlatency keeps the line on the main session)"
            )

    def publish_rates(self, t_us: int, live: float, run: float) -> None:
        """NAMED_VALUE_FLOAT rtf (live, over about a wall second) and rtf_run (since the start), the held count
        and which line the run flies on."""
        ms = t_us // 1000
        self.bus.publish(self.bus.mav.named_value_float_encode(ms, b"rtf", live))
        self.bus.publish(self.bus.mav.named_value_float_encode(ms, b"rtf_run", run))
        self.bus.publish(self.bus.mav.named_value_int_encode(ms, b"held", self.counters["held"]))
        self.bus.publish(self.bus.mav.named_value_int_encode(ms, b"line_local", int(self.bus.line_used == "local")))

    def advance(self, k0: int, k_end: int, t_us: int) -> None:
        """The frame's truth, then the plant sub-steps k0..k_end-1 at its dt holding the frame's command
        (compiled); VehicleLost when the state leaves the simulated world."""
        x, k, t, dt_us = self.x, k0, t_us * 1e-6, self.sc.dt_us
        while k < k_end:
            draws, row0, rows = self.noise.take(k_end - k)
            first = k == k0
            done = self._advance_frame(x, self.cmd, t, self.plant, self.truth, first, k, rows, dt_us, draws, row0,
                                       self.x_next, self.fields)  # fmt: skip
            if first:
                self._truth_rows.add(self.truth, t_us)
            k += abs(done)
            self.counters["steps"] = k
            if done < 0:
                where = f"state {np.round(x[:3], 1)}; system {self.bus.sysid}"  # (logseries.vehicle_lost reads it)
                raise VehicleLost(f"vehicle lost at t = {k * self.sc.dt:.3f} s ({where})", self.bus.sysid)
        self.counters["frames"] += 1

    def run(self, duration: float, progress=None) -> dict:
        """Fly this vehicle alone (a world of one) for ``duration`` simulated seconds; returns its counters."""
        return fly([self], duration, self.speed, progress)[0][self.bus.sysid]

    def summarise(self, wall: float, cpu_s: float) -> dict:
        """The counters at the end of a run of ``wall`` seconds that took ``cpu_s`` of the stepping thread."""
        self.count_foreign_commands()
        counters = self.counters
        counters["wall_s"] = round(wall, 3)
        counters["rtf"] = round(counters["steps"] * self.sc.dt_us * 1e-6 / max(wall, 1e-9), 3)
        counters["wait_us_per_frame"] = round(1e6 * self.wait_s / max(counters["frames"], 1), 1)
        counters["cpu_us_per_frame"] = round(1e6 * cpu_s / max(counters["frames"], 1), 1)
        counters["line"] = self.bus.line_used  # "local" or "zenoh": read "local line" in the summary
        return counters
