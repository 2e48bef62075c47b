"""Failsafes, in simulated time.

State loss: no ODOMETRY for more than ``state_gap_us`` while the simulator's clock (SYSTEM_TIME)
runs on: the last command is held (answered at the clock's time, so a lockstep simulator goes on)
and the HEARTBEAT says MAV_STATE_CRITICAL until a state arrives again. Ground-station loss: a GCS
whose HEARTBEAT was seen and then stops for ``gcs_timeout_us`` switches trajectory to hold (the
process decides what to switch; a mission flies on, it is autonomous by design). Sans-IO.
"""

from __future__ import annotations

from helisitl.protocol.constants import SEVERITY_CRITICAL

from .events import Status


class Failsafes:
    def __init__(self, state_gap_us: int, gcs_timeout_us: int):
        self.state_gap_us, self.gcs_timeout_us = state_gap_us, gcs_timeout_us
        self.state_lost = False
        self.gcs_seen_us: int | None = None

    def on_state(self, t_us: int) -> list[Status]:
        """A state arrived: the state-loss failsafe ends."""
        if not self.state_lost:
            return []
        self.state_lost = False
        return [Status(f"state restored at t={t_us / 1e6:.2f} s")]

    def on_clock(self, t_us: int, last_state_us: int | None) -> tuple[bool, list[Status]]:
        """(holding: the state is overdue, answer with the held command; status on entering)."""
        if last_state_us is None or t_us - last_state_us <= self.state_gap_us:
            return False, []
        if self.state_lost:
            return True, []
        self.state_lost = True
        gap = (t_us - last_state_us) / 1e6
        return True, [Status(f"FAILSAFE no state for {gap:.2f} s: holding command", SEVERITY_CRITICAL)]

    def on_gcs_heartbeat(self, now_us: int) -> None:
        self.gcs_seen_us = now_us

    def gcs_lost(self, t_us: int) -> bool:
        """True once, when a ground station that was heard has been silent for too long."""
        if self.gcs_seen_us is None or t_us - self.gcs_seen_us <= self.gcs_timeout_us:
            return False
        self.gcs_seen_us = None
        return True
