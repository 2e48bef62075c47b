"""Failsafes, in simulated time.

State loss: no ODOMETRY for more than ``state_gap_us`` while the simulator's clock (SYSTEM_TIME)
runs on: the last command is held (answered at the clock's time, so a lockstep simulator goes on)
and the HEARTBEAT says MAV_STATE_CRITICAL until a state arrives again. Ground-station loss: a GCS
whose HEARTBEAT was seen and then stops for ``gcs_timeout_us`` of simulated time AND as long in
wall time (a ground station beats in wall time, the plant runs in simulated time: a lockstep run
at 10x sees 10 simulated s between 1 Hz heartbeats) switches trajectory to hold (the process
decides what to switch; a mission flies on, it is autonomous by design). Controller fault: an
output that is not finite or beyond float32 (it cannot go on the wire) holds the last command
and says CRITICAL until an output fits again. Sans-IO: the wall clock comes in as an argument (or, for
:class:`GroundStationWatch`, a callable).

Each timer counts only frames from the party it watches: the state and the clock come
from the simulator (the process subscribes to its ids only and drops others), and the ground-station
timer is refreshed only by a MAV_TYPE_GCS HEARTBEAT from ``gcs_sysid`` (ArduPilot's SYSID_MYGCS;
default the ground-station convention 255), which may never be the vehicle's own system id.
"""

from __future__ import annotations

from collections.abc import Callable

from helisitl.protocol.constants import GCS_SYSID, MAV_TYPE_GCS, SEVERITY_CRITICAL

from .events import Refusals, Status


class Failsafes:
    def __init__(self, state_gap_us: int, gcs_timeout_us: int, *, gcs_sysid: int = GCS_SYSID,
                 own_sysid: int | None = None):  # fmt: skip
        if gcs_sysid == own_sysid:
            raise ValueError(f"the ground station to watch (system {gcs_sysid}) cannot be the vehicle itself")
        self.state_gap_us, self.gcs_timeout_us = state_gap_us, gcs_timeout_us
        self.gcs_sysid = gcs_sysid
        self.state_lost = False
        self.ctrl_fault = False  # the controller's last output did not fit the wire (non-finite)
        self.gcs_seen_us: int | None = None
        self.gcs_seen_wall: float | None = None

    @property
    def critical(self) -> bool:
        """The HEARTBEAT's MAV_STATE_CRITICAL: a state or controller failsafe in force."""
        return self.state_lost or self.ctrl_fault

    def on_state(self, t_us: int, last_state_us: int | None = None) -> list[Status]:
        """A state arrived: the state-loss failsafe ends. A gap since ``last_state_us`` longer than the
        state gap was a loss too, reported on entering and then ended: the clock and the state travel
        different sessions (the lockstep line), so the ticks of a gap may come after the state ending it."""
        statuses = [] if last_state_us is None else self.on_clock(t_us, last_state_us)[1]
        if not self.state_lost:
            return statuses
        self.state_lost = False
        return [*statuses, Status(f"state restored at t={t_us / 1e6:.2f} s")]

    def on_clock(self, t_us: int, last_state_us: int | None) -> tuple[bool, list[Status]]:
        """(holding: the state is overdue, answer with the held command; status on entering)."""
        if last_state_us is None or t_us - last_state_us <= self.state_gap_us:
            return False, []
        if self.state_lost:
            return True, []
        self.state_lost = True
        gap = (t_us - last_state_us) / 1e6
        return True, [Status(f"FAILSAFE no state for {gap:.2f} s: holding command", SEVERITY_CRITICAL)]

    def on_controller_output(self, t_us: int, fits: bool) -> list[Status]:
        """The controller's output at ``t_us`` fits float32 (``fits``) or not: status on entering
        (hold the last command, the process restarts the controller) and on leaving the fault."""
        if not fits:
            if self.ctrl_fault:
                return []
            self.ctrl_fault = True
            return [Status(f"FAILSAFE controller output not finite at t={t_us / 1e6:.2f} s: holding command",
                           SEVERITY_CRITICAL)]  # fmt: skip
        if not self.ctrl_fault:
            return []
        self.ctrl_fault = False
        return [Status(f"controller output finite again at t={t_us / 1e6:.2f} s")]

    def watches(self, sysid: int, mav_type: int) -> bool:
        """A HEARTBEAT from system ``sysid`` of ``mav_type`` is the watched ground station's."""
        return mav_type == MAV_TYPE_GCS and sysid == self.gcs_sysid

    def on_gcs_heartbeat(self, now_us: int, wall_s: float | None = None) -> None:
        """The watched ground station beat (the caller checked :meth:`watches`)."""
        self.gcs_seen_us, self.gcs_seen_wall = now_us, wall_s

    def gcs_lost(self, t_us: int, wall_s: float | None = None) -> bool:
        """True once, when a ground station that was heard has been silent for too long: in simulated
        time and, when the wall clock is given (``wall_s``, monotonic seconds), in wall time too."""
        if self.gcs_seen_us is None or t_us - self.gcs_seen_us <= self.gcs_timeout_us:
            return False
        if wall_s is not None and self.gcs_seen_wall is not None:
            if wall_s - self.gcs_seen_wall <= self.gcs_timeout_us * 1e-6:
                return False
        self.gcs_seen_us = self.gcs_seen_wall = None
        return True


class GroundStationWatch:
    """HEARTBEAT as a service: the watched ground station's refreshes the GCS-loss timer (in simulated and
    wall time); another ground station's is refused, reported once per sender; any other party's is ignored."""

    handles = ("HEARTBEAT",)
    addressed = False  # a HEARTBEAT names no target

    def __init__(self, failsafes: Failsafes, refusals: Refusals, wall: Callable[[], float]):
        self.failsafes, self.refusals, self._wall = failsafes, refusals, wall

    def handle(self, msg, now_us: int) -> list[Status]:
        sender = (msg.get_srcSystem(), msg.get_srcComponent())
        if self.failsafes.watches(sender[0], msg.type):
            self.failsafes.on_gcs_heartbeat(now_us, self._wall())
            return []
        if msg.type == MAV_TYPE_GCS:  # a ground station the vehicle does not watch
            why = f"the ground station watched is system {self.failsafes.gcs_sysid}"
            return self.refusals.refuse("HEARTBEAT", sender, why)
        return []
