"""``heli-autopilot``: the autopilot process, a thin shell around ``autopilot.controller``.

Each ODOMETRY from the simulator becomes the measurement (the same ``wire_state`` functions as
the in-process loop), the controller steps, and HIL_ACTUATOR_CONTROLS goes back echoing the
state's ``time_usec``, followed by HELI_CTRL_POS / HELI_CTRL_ATT for the log.

First cut of the process issue: references and bounds come from the scenario file (not yet
over MAVLink), and there are no modes, parameters or failsafes yet.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from helisitl import bus as busmod
from helisitl import scenario as scenario_mod
from helisitl.inprocess import evaluate_references
from helisitl.wire_state import ODOMETRY_FIELDS, normalise_command, odometry_to_state

from .controller import O_ATT_D, O_POS_D, O_THRUST, POS_SIZE, REF_SIZE, new_buffers, run_step

HIL_LOCKSTEP_FLAG = 1  # HIL_ACTUATOR_CONTROLS.flags bit 0: lockstep
MAV_MODE_FLAG_SAFETY_ARMED = 128


def _triples(out, first, count):
    return [out[first + 3 * i : first + 3 * i + 3] for i in range(count)]


def serve(sc, bus, stop_after_steps: int | None = None) -> int:
    """Answer every ODOMETRY with a command; returns the number of steps served."""
    odom_sub = bus.subscribe("ODOMETRY")
    state, cmd, out, work = new_buffers()
    refs = np.empty(REF_SIZE)
    fields = np.empty(ODOMETRY_FIELDS)
    meas = np.empty(12)
    controls = np.zeros(16)
    table = sc.reference_table()
    g = sc.gains
    dt = sc.dt
    last_us = None
    served = 0
    while stop_after_steps is None or served < stop_after_steps:
        msg = odom_sub.recv(timeout=1.0)
        if msg is None:
            continue
        if msg.time_usec == last_us:  # a re-sent state: answer again, do not step twice
            bus.publish(bus.mav.hil_actuator_controls_encode(msg.time_usec, controls, MAV_MODE_FLAG_SAFETY_ARMED,
                                                             HIL_LOCKSTEP_FLAG))  # fmt: skip
            continue
        fields[:] = (msg.x, msg.y, msg.z, *msg.q, msg.vx, msg.vy, msg.vz, msg.rollspeed, msg.pitchspeed,
                     msg.yawspeed)  # fmt: skip
        odometry_to_state(fields, meas)
        t = msg.time_usec * 1e-6
        evaluate_references(table, t, refs)
        run_step(meas, refs, g, state, dt, last_us is None, cmd, out, work)
        normalise_command(cmd, g.thrust_fullscale, g.torque_fullscale, controls)
        bus.publish(bus.mav.hil_actuator_controls_encode(msg.time_usec, controls, MAV_MODE_FLAG_SAFETY_ARMED,
                                                         HIL_LOCKSTEP_FLAG))  # fmt: skip
        bus.publish(bus.mav.heli_ctrl_pos_encode(msg.time_usec, *_triples(out, O_POS_D, 14), out[O_THRUST]))
        bus.publish(bus.mav.heli_ctrl_att_encode(msg.time_usec, *_triples(out, O_ATT_D, 15)))
        last_us = msg.time_usec
        served += 1
    return served


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="heli-autopilot", description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--sysid", type=int, default=1)
    busmod.add_bus_arguments(ap)
    a = ap.parse_args(argv)
    try:
        sc = scenario_mod.load(a.scenario)
    except scenario_mod.ScenarioError as exc:
        print(f"heli-autopilot: {exc}", file=sys.stderr)
        return 2
    assert POS_SIZE == 43
    with busmod.Bus(a.run_id, sysid=a.sysid, compid=1, name="autopilot", config=busmod.config_from_args(a)) as bus:
        try:
            serve(sc, bus)
        except KeyboardInterrupt:
            return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
