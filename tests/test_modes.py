"""The mode machine and the mission execution on their own: events in, state and effects out, no bus."""

import numpy as np
import pytest

from autopilot.services import mission as protocol
from autopilot.services.arming import Readiness
from autopilot.services.events import Refusal, Reply, Status
from autopilot.services.helm import Helm
from autopilot.services.mission_execution import MissionExecution
from autopilot.services.modes import ModeMachine, Prospects
from autopilot.services.waypoints import Leg, MissionRun
from helisitl.protocol import constants as c

HERE = (1.0, 2.0, -3.0, 0.5)
READY = Readiness(flying=False)  # the machine knows whether it flies: this flag is not read
ANYTHING = Prospects(has_trajectory=True, has_mission=True, here=HERE)


def texts(effects) -> list[str]:
    return [e.text for e in effects if isinstance(e, Status | Refusal)]


def flying(mode=c.HOLD) -> ModeMachine:
    machine = ModeMachine()
    assert machine.arm(True, False, READY).result == c.MAV_RESULT_ACCEPTED
    assert machine.set_mode(mode, ANYTHING).entered == mode
    assert machine.active
    return machine


# -- arming ---------------------------------------------------------------------------------------------
def test_a_disarm_in_flight_is_refused_with_a_reason_unless_forced():
    machine = flying()
    refused = machine.arm(False, False, READY)
    assert refused.result == c.MAV_RESULT_DENIED and machine.armed
    assert isinstance(refused.effects[0], Refusal) and "disarm refused: flying" in refused.effects[0].text
    forced = machine.arm(False, True, READY)
    assert forced.result == c.MAV_RESULT_ACCEPTED and not machine.armed and not machine.active
    assert forced.effects[0].severity == c.SEVERITY_CRITICAL and forced.effects[0].text.startswith("disarmed (forced")


def test_on_the_ground_a_disarm_is_accepted_and_said():
    machine = ModeMachine()
    machine.arm(True, False, READY)
    assert not machine.active  # armed in standby: on the ground
    change = machine.arm(False, False, READY)
    assert change.result == c.MAV_RESULT_ACCEPTED and not machine.armed and texts(change.effects) == ["disarmed"]
    assert machine.arm(False, False, READY).effects == []  # nothing to do: nothing said


@pytest.mark.parametrize(("ready", "why"), [(Readiness(False, state_lost=True), "no state"),
                                             (Readiness(False, ctrl_fault=True), "controller fault"),
                                             (Readiness(False, state_finite=False), "state not finite")])  # fmt: skip
def test_arming_is_refused_while_not_ready_unless_forced(ready, why):
    machine = ModeMachine()
    change = machine.arm(True, False, ready)
    assert change.result == c.MAV_RESULT_TEMPORARILY_REJECTED and not machine.armed and why in texts(change.effects)[0]
    assert machine.arm(True, True, ready).result == c.MAV_RESULT_ACCEPTED and machine.armed


# -- modes ----------------------------------------------------------------------------------------------
def test_mode_standby_in_flight_is_refused_like_a_disarm_and_goes_after_a_forced_disarm():
    machine = flying()
    change = machine.set_mode(c.STANDBY, ANYTHING)
    assert change.result == c.MAV_RESULT_DENIED and machine.mode == c.HOLD and change.entered is None
    assert "mode standby refused: flying" in texts(change.effects)[0]
    machine.arm(False, True, READY)
    change = machine.set_mode(c.STANDBY, ANYTHING)
    assert (change.result, change.entered, texts(change.effects)) == (
        c.MAV_RESULT_ACCEPTED,
        c.STANDBY,
        ["mode standby"],
    )


def test_a_mode_needs_what_it_flies_and_a_refusal_changes_nothing():
    machine = ModeMachine()
    nothing = Prospects(has_trajectory=False, has_mission=False, here=HERE)
    assert machine.set_mode(c.TRAJECTORY, nothing).result == c.MAV_RESULT_DENIED
    denied = machine.set_mode(c.MISSION, nothing)
    assert denied.result == c.MAV_RESULT_DENIED and texts(denied.effects) == ["mode mission denied: no mission"]
    assert machine.set_mode(99, ANYTHING).result == c.MAV_RESULT_UNSUPPORTED
    assert machine.mode == c.STANDBY


def test_hold_holds_where_it_was_entered_and_a_second_hold_takes_the_point_again():
    machine = ModeMachine()
    assert machine.set_mode(c.HOLD, ANYTHING).entered == c.HOLD and machine.hold_point == HERE
    again = machine.set_mode(c.HOLD, Prospects(True, True, (5.0, 5.0, -5.0, 0.0)))
    assert again.result == c.MAV_RESULT_ACCEPTED and again.entered is None and again.effects == []
    assert machine.hold_point == (5.0, 5.0, -5.0, 0.0)


def test_ground_station_lost_turns_a_flown_trajectory_into_hold_and_leaves_the_rest_flying():
    machine = flying(c.TRAJECTORY)
    change = machine.ground_station_lost(HERE)
    assert machine.mode == c.HOLD and machine.hold_point == HERE and change.entered == c.HOLD
    assert [(e.text, e.severity) for e in change.effects] == [
        ("mode hold", c.SEVERITY_INFO), ("FAILSAFE ground station lost: hold", c.SEVERITY_CRITICAL)]  # fmt: skip
    for mode in (c.MISSION, c.HOLD):
        machine = flying(mode)
        assert texts(machine.ground_station_lost(HERE).effects) == ["ground station lost"] and machine.mode == mode


# -- mission execution ----------------------------------------------------------------------------------
class _Server:
    """What the execution reads of the mission protocol: the items and navigation legs in force."""

    def __init__(self, n_items=0):
        self.items = list(range(n_items))
        self.legs = [Leg(seq, (10.0 * (seq + 1), 0.0, -5.0), 0.0, 2.0, 0.5) for seq in range(n_items)]


def mission_of(n_items=2, started=True):
    server, machine = _Server(n_items), ModeMachine()
    resume = ((0.0, 0.0, -5.0), 0.0) if started else None
    execution = MissionExecution(server, machine, lambda: resume, lambda: ANYTHING)
    execution.run = MissionRun(list(server.legs))
    return server, machine, execution, Helm(machine, execution, lambda: ANYTHING, lambda: READY)


def current(effects) -> list[tuple]:
    return [(e.fields["seq"], e.fields["mission_state"]) for e in effects
            if isinstance(e, Reply) and e.name == "MISSION_CURRENT"]  # fmt: skip


def test_mission_current_says_no_mission_then_not_started_active_and_paused():
    _, _, execution, helm = mission_of(0)
    assert execution.state() == c.MISSION_STATE_NO_MISSION
    assert execution.current().fields["total"] == c.MISSION_TOTAL_NONE
    _, machine, execution, helm = mission_of(2)
    assert execution.state() == c.MISSION_STATE_NOT_STARTED
    assert helm.set_mode(c.MISSION)[0] == c.MAV_RESULT_ACCEPTED and execution.state() == c.MISSION_STATE_ACTIVE
    assert execution.current().fields["mission_mode"] == c.MISSION_MODE_ACTIVE
    helm.set_mode(c.HOLD)
    execution.seq = 1
    assert execution.state() == c.MISSION_STATE_PAUSED


def test_set_current_out_of_range_fails_and_minus_one_keeps_the_item():
    _, _, execution, helm = mission_of(2)
    result, effects = helm.set_mission_current(5)
    assert result == c.MAV_RESULT_FAILED and texts(effects) == ["no mission item 5"] and execution.seq == 0
    result, effects = helm.set_mission_current(1)
    assert result == c.MAV_RESULT_ACCEPTED and current(effects) == [(1, c.MISSION_STATE_PAUSED)]
    assert helm.set_mission_current(-1)[0] == c.MAV_RESULT_ACCEPTED and execution.seq == 1


def test_mission_start_short_of_the_end_is_refused_and_changes_nothing():
    _, machine, execution, helm = mission_of(3)
    result, effects = helm.start_mission(1, 1)
    assert result == c.MAV_RESULT_DENIED and "runs to item 2" in texts(effects)[0] and machine.mode == c.STANDBY
    result, effects = helm.start_mission(1, 2)
    assert result == c.MAV_RESULT_ACCEPTED and machine.mode == c.MISSION and execution.seq == 1


def test_entering_mission_in_flight_starts_from_the_desired_point_and_a_finished_one_from_its_start():
    _, _, execution, helm = mission_of(2)
    execution.run.done, execution.seq = True, 1
    helm.set_mode(c.MISSION)
    assert execution.seq == 0 and execution.start_from == ((0.0, 0.0, -5.0), 0.0)


def test_flying_the_mission_reaches_each_item_in_order_then_holds_the_last_point():
    _, machine, execution, helm = mission_of(2)
    machine.arm(True, False, READY)
    helm.set_mode(c.MISSION)
    refs, meas = np.zeros(8), np.zeros(12)
    low, up = np.full(3, -100.0), np.full(3, 100.0)
    meas[2] = -5.0
    said, t_us = [], 0
    for _ in range(4000):  # 40 s at 100 Hz: the vehicle is where it is asked to be
        said += execution.desired(t_us, meas, refs, True, 0.0, low, up)
        meas[0:3] = refs[0:3]
        t_us += 10_000
    reached = [e.fields["seq"] for e in said if isinstance(e, Reply) and e.name == "MISSION_ITEM_REACHED"]
    assert reached == [0, 1] and execution.state() == c.MISSION_STATE_COMPLETE
    assert "mission complete: holding the last point" in texts(said)
    assert refs[0] == pytest.approx(20.0) and current(said)[-1] == (1, c.MISSION_STATE_COMPLETE)


def test_clearing_the_mission_being_flown_switches_to_hold():
    _, machine, execution, helm = mission_of(2)
    helm.set_mode(c.MISSION)
    out = execution.on_protocol([], [protocol.Installed(items=(), legs=(), local_scale=protocol.SPEC_SCALE)])
    assert machine.mode == c.HOLD and texts(out) == ["mission cleared", "mode hold"]
    assert out[-1].fields["mission_mode"] == c.MISSION_MODE_SUSPENDED  # said after the switch
