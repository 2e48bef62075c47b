"""What the vehicle's commands act on: the mode machine and the mission execution, behind one narrow face.

:class:`autopilot.services.commands.CommandService` decodes a command and calls these; each returns the
MAV_RESULT and the effects (:mod:`autopilot.services.events`) in order. What the machines do not hold
themselves comes in as callables from the process: where the vehicle is (the point hold holds), whether
it is ready to arm, whether a trajectory is in force.
"""

from __future__ import annotations

from collections.abc import Callable

from helisitl.protocol.constants import MAV_RESULT_DENIED, MISSION

from .arming import Readiness
from .mission_execution import MissionExecution
from .modes import Change, ModeMachine, Prospects


class Helm:
    def __init__(self, modes: ModeMachine, mission: MissionExecution, prospects: Callable[[], Prospects],
                 readiness: Callable[[], Readiness]):  # fmt: skip
        self.modes, self.mission = modes, mission
        self._prospects, self._readiness = prospects, readiness

    def arm(self, arm: bool, force: bool = False) -> tuple[int, list]:
        change = self.modes.arm(arm, force, self._readiness())
        return change.result, change.effects

    def set_mode(self, mode: int) -> tuple[int, list]:
        change = self.modes.set_mode(mode, self._prospects())
        self.follow(change)
        return change.result, change.effects

    def follow(self, change: Change) -> None:
        """Start what the mode entered needs (a mission starts from where the vehicle is)."""
        if change.entered == MISSION:
            self.mission.on_entered()

    def start_mission(self, first: int, last: int = 0) -> tuple[int, list]:
        refused = self.mission.prepare_start(first, last)
        if refused is not None:
            return MAV_RESULT_DENIED, refused
        return self.set_mode(MISSION)

    def set_mission_current(self, seq: int, reset: bool = False) -> tuple[int, list]:
        return self.mission.set_current(seq, reset)
