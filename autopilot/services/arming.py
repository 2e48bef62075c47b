"""The safety rules of arming and disarming, as real autopilots keep them (a pure function).

A disarm while flying is refused unless forced (MAV_CMD_COMPONENT_ARM_DISARM param2 = 21196): the rotor
would stop in the air. "Flying" is what the vehicle reports as EXTENDED_SYS_STATE.landed_state: this plant
has no ground contact, so it is in the air while armed in a flying mode (trajectory, hold, mission) and on
the ground in standby or disarmed; the caller passes that same flag to both. The refusal is
MAV_RESULT_DENIED, as PX4 answers ("Disarming denied: not landed").

Mode standby stops the controller (zero command): in the air that is a disarm by another name, so a switch
to standby while flying is refused too (MAV_RESULT_DENIED); a mode change has no force code, and a forced
disarm is the way to stop the rotor in the air.

Arming is refused, unless forced, while the vehicle is not ready: the state-loss failsafe in force, a
controller fault in force, or a state that is not finite. That is MAV_RESULT_TEMPORARILY_REJECTED (the
dialect's own example: "can't arm because have not got GPS lock"): each condition clears by itself. No
state yet is not "not ready": the stack arms the autopilot before the simulator's first state, then the
state-loss timer only starts with that state.
"""

from __future__ import annotations

from dataclasses import dataclass

from helisitl.protocol.constants import ARM_FORCE_MAGIC, MAV_RESULT_DENIED, MAV_RESULT_TEMPORARILY_REJECTED


@dataclass(frozen=True)
class Readiness:
    """What the arming checks look at."""

    flying: bool  # = EXTENDED_SYS_STATE.landed_state IN_AIR
    state_lost: bool = False
    ctrl_fault: bool = False
    state_finite: bool = True


def refusal(arm: bool, force: bool, armed: bool, ready: Readiness) -> tuple[int, str] | None:
    """(MAV_RESULT, why) when the arm (``arm``) or disarm is refused, else None (done, or nothing to do)."""
    if force or arm == armed:
        return None
    if not arm:
        if ready.flying:
            return MAV_RESULT_DENIED, f"disarm refused: flying (force with param2 = {ARM_FORCE_MAGIC})"
        return None
    reasons = [why for bad, why in ((ready.state_lost, "no state (state-loss failsafe in force)"),
                                    (ready.ctrl_fault, "controller fault in force"),
                                    (not ready.state_finite, "state not finite")) if bad]  # fmt: skip
    if reasons:
        return MAV_RESULT_TEMPORARILY_REJECTED, "arming refused: " + ", ".join(reasons)
    return None


def standby_refusal(flying: bool) -> tuple[int, str] | None:
    """(MAV_RESULT, why) when a switch to mode standby is refused, else None."""
    if flying:
        return (
            MAV_RESULT_DENIED,
            f"mode standby refused: flying (a disarm forced with param2 = {ARM_FORCE_MAGIC} stops)",
        )
    return None
