"""A run's bring-up, one order for ``heli-sitl run`` and the test harness: the recorder (waited for by its
liveliness: it is subscribed), the autopilot (waited for by its HEARTBEAT), the scenario loaded over
MAVLink as a mission script would load it, armed, in mode trajectory; then the simulator, whose first step
starts the clock. A child that exits or is stopped meanwhile fails the bring-up at once, naming it. A fleet in
one world (:func:`bring_up_fleet`) brings up each vehicle's autopilot so, the first alone (on a fresh checkout it
compiles the hot path into numba's cache; N compiling at once on two cores went past the start-up bound), then
the others together.
"""

from __future__ import annotations

import time

from helisitl.protocol.constants import AXIS_NAMES, TRAJECTORY_AXES

from .plan import AUTOPILOT, RECORDER, SIMULATOR, RunPlan, member_name
from .supervisor import Child, ChildFailed, Supervisor

RECORDER_UP_S = 60.0  # wall seconds the recorder gets to join the bus
AUTOPILOT_UP_S = 120.0  # ... and the autopilot to beat (imports, compiled code caches)


def load_scenario(vehicle, sc) -> None:
    """The scenario's references into the autopilot, as a mission script would send them:
    boundaries first (the SPA needs them), then the trajectory, each acknowledged."""
    for axis, name in enumerate(AXIS_NAMES):
        vehicle.boundaries.set(axis, sc.lower[name], sc.upper[name])
    for axis in TRAJECTORY_AXES:
        vehicle.trajectory.set(axis, sc.trajectory[AXIS_NAMES[axis]])


def wait_for_recorder(bus, recorder: Child, timeout: float = RECORDER_UP_S) -> None:
    """The recorder's liveliness (it is subscribed); its exit (e.g. an unwritable log) is seen at once."""
    deadline = time.monotonic() + timeout
    with bus.watch_peers(name=RECORDER) as watch:
        while time.monotonic() < deadline:
            recorder.check()
            event = watch.recv(0.1)
            if event is not None and event.alive:
                return
    recorder.check()
    raise ChildFailed(f"the recorder did not join the bus within {timeout:g} s")


def heard_heartbeat(vehicle) -> bool:
    vehicle.pump()
    if "HEARTBEAT" in vehicle.last:
        return True
    time.sleep(0.05)
    return False


def bring_up_vehicle(plan: RunPlan, supervisor: Supervisor, bus, vehicle, sc, fly: bool = True) -> None:
    """Recorder and autopilot up, and (``fly``) the scenario loaded, armed, mode trajectory: everything
    but the simulator. ``vehicle``: a gcs.Vehicle on ``bus``."""
    wait_for_recorder(bus, supervisor.start(plan.child(RECORDER)))
    supervisor.start(plan.child(AUTOPILOT))
    supervisor.wait(lambda: heard_heartbeat(vehicle), "the autopilot's HEARTBEAT", AUTOPILOT_UP_S)
    if fly:
        load_scenario(vehicle, sc)
        vehicle.action.arm()
        vehicle.action.set_mode("trajectory")


def bring_up_fleet(plan: RunPlan, supervisor: Supervisor, bus, vehicles: dict, scenarios: dict,
                   fly: bool = True) -> None:  # fmt: skip
    """:func:`bring_up_vehicle` for a world: ``vehicles`` sysid -> gcs.Vehicle on ``bus``, ``scenarios`` sysid ->
    that vehicle's scenario (moved by its offset); their autopilots the first alone, then the others together."""
    wait_for_recorder(bus, supervisor.start(plan.child(RECORDER)))
    sysids = list(vehicles)
    for group in (sysids[:1], sysids[1:]):
        for sysid in group:
            supervisor.start(plan.child(member_name(AUTOPILOT, sysid)))
        for sysid in group:
            vehicle = vehicles[sysid]
            supervisor.wait(lambda v=vehicle: heard_heartbeat(v), f"autopilot {sysid}'s HEARTBEAT", AUTOPILOT_UP_S)
            if fly:
                load_scenario(vehicle, scenarios[sysid])
                vehicle.action.arm()
                vehicle.action.set_mode("trajectory")


def start_simulator(plan: RunPlan, supervisor: Supervisor) -> Child:
    return supervisor.start(plan.child(SIMULATOR))
