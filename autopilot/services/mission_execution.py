"""Flying the uploaded mission: the current item, reached items, advancing, holding at the end (sans-IO).

The mission protocol (:mod:`autopilot.services.mission`) installs a mission; this module flies it. In mode
mission the desired X, Y, Z, psi come from the waypoint trajectory of :mod:`autopilot.services.waypoints`
instead of the reference table (they go through the SPA like any desired signal, and the bounds stay the
table's). The current item is MISSION_CURRENT's ``seq``: sent on every change and on request, with the
mission's state (no mission, not started, active, paused, complete). A reached item is a
MISSION_ITEM_REACHED and a status text; at the end the last point is held (the trajectory stays there).

A mission entered, started again or replaced in flight starts from where the vehicle is asked to be (the
desired point of the last control step), so the desired signal does not jump; a finished mission flies
again from its first item. Clearing the mission being flown switches to hold.

Every method returns the effects of :mod:`autopilot.services.events`, in the order they are to be sent.
"""

from __future__ import annotations

from collections.abc import Callable

from helisitl.protocol.constants import (
    HOLD,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_FAILED,
    MISSION,
    MISSION_MODE_ACTIVE,
    MISSION_MODE_SUSPENDED,
    MISSION_STATE_ACTIVE,
    MISSION_STATE_COMPLETE,
    MISSION_STATE_NO_MISSION,
    MISSION_STATE_NOT_STARTED,
    MISSION_STATE_PAUSED,
    MISSION_TOTAL_NONE,
    SEVERITY_WARNING,
)

from . import mission as protocol
from . import waypoints
from .events import Refusal, Reply, Status, reply
from .modes import ModeMachine, Prospects

Point = tuple[tuple[float, float, float], float]  # (x, y, z), psi


class MissionExecution:
    def __init__(self, server: protocol.MissionServer, modes: ModeMachine, resume_point: Callable[[], Point | None],
                 prospects: Callable[[], Prospects]):  # fmt: skip
        # resume_point: the desired point of the last control step (None before the controller runs);
        # prospects: what a switch to hold needs (a mission cleared while flown)
        self.server, self.modes = server, modes
        self._resume_point, self._prospects = resume_point, prospects
        self.run = waypoints.MissionRun([])
        self.seq = 0  # the current mission item (MISSION_CURRENT)
        self.start_from: Point | None = None  # where to start at the next control step (None: where it is)

    @property
    def flying(self) -> bool:
        return self.modes.mode == MISSION

    # -- MISSION_CURRENT ------------------------------------------------------------------------------
    def state(self) -> int:
        if not self.server.legs:
            return MISSION_STATE_NO_MISSION
        if self.run.done:
            return MISSION_STATE_COMPLETE
        if self.flying:
            return MISSION_STATE_ACTIVE
        return MISSION_STATE_NOT_STARTED if self.seq == 0 else MISSION_STATE_PAUSED

    def current(self) -> Reply:
        total = len(self.server.items) or MISSION_TOTAL_NONE
        mode = MISSION_MODE_ACTIVE if self.flying else MISSION_MODE_SUSPENDED
        return reply("MISSION_CURRENT", self.seq, total, self.state(), mode)

    # -- where a mission (re)starts -------------------------------------------------------------------
    def restart_here(self) -> None:
        self.start_from = self._resume_point()

    def on_entered(self) -> None:
        """Mode mission was entered from another mode."""
        if self.run.done:  # a finished mission flies again from its start
            self.seq = 0
        self.restart_here()

    def _set_current(self, seq: int) -> list:
        self.seq = seq
        if self.flying:
            self.restart_here()
        else:
            self.run.done = False
        return [self.current()]

    # -- the commands ---------------------------------------------------------------------------------
    def prepare_start(self, first: int, last: int) -> list | None:
        """MAV_CMD_MISSION_START before the switch to mode mission: a refusal's effects, else None."""
        n = len(self.server.items)
        if last not in (0, n - 1):  # the mission always runs to its end
            return [Refusal(f"mission start: last item {last} refused (the mission runs to item {n - 1})")]
        if self.server.legs and 0 <= first < max(n, 1):
            self.seq = first
            self.run.done = False
            if self.flying:
                self.restart_here()
        return None

    def set_current(self, seq: int, reset: bool) -> tuple[int, list]:
        """MAV_CMD_DO_SET_MISSION_CURRENT: -1 keeps the current item (with ``reset``: a finished mission may
        fly again); an item out of range is MAV_RESULT_FAILED, as common.xml says."""
        if seq == -1 and self.server.items:
            seq = self.seq
        if not 0 <= seq < len(self.server.items):
            return MAV_RESULT_FAILED, [Refusal(f"no mission item {seq}")]
        if reset:
            self.run.done = False
        return MAV_RESULT_ACCEPTED, self._set_current(seq)

    # -- the protocol's events ------------------------------------------------------------------------
    def on_protocol(self, replies, events) -> list:
        """What the mission protocol answered and decided (a mission installed, an item made current)."""
        out = list(replies)
        for ev in events:
            if isinstance(ev, protocol.Installed):
                out += self._install(ev)
            elif isinstance(ev, protocol.SetCurrent):
                out += self._set_current(ev.seq)
            elif isinstance(ev, protocol.Refused):
                out.append(Status(f"mission refused: {ev.why}", SEVERITY_WARNING))
        return out

    def _install(self, ev: protocol.Installed) -> list:
        self.run = waypoints.MissionRun(list(ev.legs))
        self.seq = 0
        if ev.items:
            local = any(i.frame == protocol.FRAME_LOCAL_NED and i.is_int for i in ev.items)
            scale = {protocol.SPEC_SCALE: "", protocol.MAVPROXY_SCALE: ", local x/y read as 1e7"}[ev.local_scale]
            out: list = [Status(f"mission of {len(ev.items)} items accepted{scale if local else ''}")]
        else:
            out = [Status("mission cleared")]
        if self.flying:
            if ev.legs:  # a new mission while flying one: start it from where we are
                self.restart_here()
            else:
                out += self.modes.set_mode(HOLD, self._prospects()).effects
        return [*out, self.current()]

    # -- the control step -----------------------------------------------------------------------------
    def desired(self, t_us: int, meas, refs_now, started: bool, h_pos: float, low, up) -> list:
        """Overwrite the desired X, Y, Z, psi in ``refs_now`` with the waypoint trajectory at ``t_us``;
        ``started``: the controller ran at the last step (else the mission starts where the vehicle is)."""
        t, position = t_us * 1e-6, (meas[0], meas[1], meas[2])
        out = []
        if self.start_from is not None or not started:
            point, heading = self.start_from or (position, meas[8])
            self.start_from = None
            out += self._on_run(self.run.start(t, point, heading, self._leg_index(self.seq)))
        refs_now[0:4], events = self.run.desired(t, position, low, up, h_pos)
        return out + self._on_run(events)

    def _leg_index(self, seq: int) -> int:
        """The first navigation leg at or after mission item ``seq``."""
        return next((i for i, leg in enumerate(self.run.legs) if leg.seq >= seq), len(self.run.legs))

    def _on_run(self, events) -> list:
        out: list = []
        for ev in events:
            if ev.kind == "current":
                self.seq = ev.seq
                out.append(self.current())
            elif ev.kind == "reached":
                out += [reply("MISSION_ITEM_REACHED", ev.seq), Status(f"reached mission item {ev.seq}")]
            elif ev.kind == "complete":
                out += [self.current(), Status("mission complete: holding the last point")]
            elif ev.kind == "stalled":
                out.append(Status(f"mission item {ev.seq} not reached within {waypoints.STALL_WARNING_S:g} s of "
                                  "arriving", SEVERITY_WARNING))  # fmt: skip
        return out


class MissionService:
    """The mission protocol as a service: the protocol's answers, then what the execution makes of them.
    The protocol's upload timeouts run in wall time (``wall``: monotonic seconds), as a ground station's do."""

    handles = ("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST", "MISSION_REQUEST_INT",
               "MISSION_REQUEST", "MISSION_ACK", "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT",
               *protocol.PARTIAL_LISTS)  # fmt: skip

    def __init__(self, server: protocol.MissionServer, execution: MissionExecution, wall: Callable[[], float]):
        self.server, self.execution, self._wall = server, execution, wall

    def handle(self, msg, now_us: int = 0) -> list:
        replies, events = self.server.handle(msg, self._wall())
        out = self.execution.on_protocol(replies, events)
        if msg.get_type() == "MISSION_SET_CURRENT" and not any(isinstance(e, protocol.SetCurrent) for e in events):
            out.append(self.execution.current())  # sent whether or not the item changed (common.xml)
        return out

    def tick(self) -> list:
        """What the protocol's timers say (an upload's item re-requested, or the upload given up)."""
        return self.execution.on_protocol(*self.server.tick(self._wall()))
