"""The vehicle's mode machine: armed or not, and the custom mode it flies in (a sans-IO state machine).

Custom modes (:data:`helisitl.protocol.constants.MODE_NAMES`): standby (controller off, zero command),
trajectory (fly the reference table), hold (hold the position where the mode was entered), mission (fly the
uploaded mission). The vehicle is *active*, flying, while armed in any mode but standby: that flag is
EXTENDED_SYS_STATE's landed state and what the safety rules of :mod:`autopilot.services.arming` look at.

Each event (an arm or disarm request, a mode request, the ground station lost) goes in with what the machine
cannot know itself (whether a trajectory or a mission is in force, where the vehicle is, whether it is ready
to arm) and comes out as a :class:`Change`: the MAV_RESULT for the ack, the effects of
:mod:`autopilot.services.events` in order (a status text per transition, a :class:`Refusal` saying why a
request was refused) and the mode entered, if the mode changed, so the caller can start what the mode needs
(mission execution starts where the vehicle is). A refused request changes nothing.

Ground-station loss switches trajectory to hold (the pilot is gone, the trajectory may lead anywhere); a
mission flies on (it is autonomous by design), and so does hold.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from helisitl.protocol.constants import (
    HOLD,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_UNSUPPORTED,
    MISSION,
    MODE_NAMES,
    SEVERITY_CRITICAL,
    SEVERITY_WARNING,
    STANDBY,
    TRAJECTORY,
)

from . import arming
from .events import Refusal, Status

FLYING_MODES = (TRAJECTORY, HOLD, MISSION)


@dataclass(frozen=True)
class Change:
    """The answer to one event: ``result`` for the ack, ``effects`` in order, ``entered`` the new mode if the
    mode changed (else None)."""

    result: int
    effects: list = field(default_factory=list)
    entered: int | None = None


@dataclass(frozen=True)
class Prospects:
    """What a mode request depends on that the machine does not hold: the references and mission in force,
    and the vehicle's x, y, z, psi (the point mode hold holds)."""

    has_trajectory: bool
    has_mission: bool
    here: tuple[float, float, float, float]


class ModeMachine:
    def __init__(self):
        self.armed = False
        self.mode = STANDBY
        self.hold_point = (0.0, 0.0, 0.0, 0.0)  # x, y, z, psi held in mode hold

    @property
    def active(self) -> bool:
        """Flying: armed in a mode that runs the controller."""
        return self.armed and self.mode in FLYING_MODES

    def set_mode(self, mode: int, prospects: Prospects) -> Change:
        if mode not in MODE_NAMES:
            return Change(MAV_RESULT_UNSUPPORTED)
        if mode == TRAJECTORY and not prospects.has_trajectory:
            return Change(MAV_RESULT_DENIED)
        if mode == STANDBY and (refused := arming.standby_refusal(self.active)) is not None:
            return Change(refused[0], [Refusal(refused[1])])
        if mode == MISSION and not prospects.has_mission:
            return Change(MAV_RESULT_DENIED, [Refusal("mode mission denied: no mission")])
        if mode == HOLD:  # every accepted hold takes the point again, also from hold
            self.hold_point = tuple(prospects.here)
        if mode == self.mode:
            return Change(MAV_RESULT_ACCEPTED)
        self.mode = mode
        return Change(MAV_RESULT_ACCEPTED, [Status(f"mode {MODE_NAMES[mode]}")], entered=mode)

    def arm(self, arm: bool, force: bool, ready: arming.Readiness) -> Change:
        """Arm (``arm``) or disarm; ``ready`` without ``flying``, which the machine knows itself."""
        ready = arming.Readiness(self.active, ready.state_lost, ready.ctrl_fault, ready.state_finite)
        refused = arming.refusal(arm, False, self.armed, ready)
        if refused is not None and not force:
            return Change(refused[0], [Refusal(refused[1])])
        if arm == self.armed:
            return Change(MAV_RESULT_ACCEPTED)
        self.armed = arm
        said = "armed" if arm else "disarmed"
        if refused is not None:  # what the check would have refused, forced through
            return Change(MAV_RESULT_ACCEPTED, [Status(f"{said} (forced past: {refused[1]})", SEVERITY_CRITICAL)])
        return Change(MAV_RESULT_ACCEPTED, [Status(said)])

    def ground_station_lost(self, here: tuple[float, float, float, float]) -> Change:
        """The watched ground station went silent: a trajectory in flight becomes hold, anything else flies on."""
        if not (self.active and self.mode == TRAJECTORY):
            return Change(MAV_RESULT_ACCEPTED, [Status("ground station lost", SEVERITY_WARNING)])
        held = self.set_mode(HOLD, Prospects(has_trajectory=True, has_mission=False, here=here))
        return Change(held.result, [*held.effects, Status("FAILSAFE ground station lost: hold", SEVERITY_CRITICAL)],
                      held.entered)  # fmt: skip
