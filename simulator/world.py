"""``heli-sim --vehicles N``: one world, N helicopters stepped on one simulated clock.

Each vehicle is a :class:`simulator.vehicle.Simulator` of its own: its plant (the scenario moved by its
offset, :func:`helisitl.core.fleet.for_vehicle`), its noise stream (``default_rng`` of its seed, the seed rule of
:mod:`helisitl.core.fleet`), its bus session with its system id (so its ODOMETRY, HELI_SIM_TRUTH, HEARTBEAT,
SYSTEM_TIME go out on ``<sysid>/<SIM_COMPID>/mav/...`` keys exactly as a solo simulator's do, and the recorder, the
bridge and ``gcs.Fleet`` see N vehicles as with N independent pairs) and its lockstep line to its own autopilot
(``--line`` as for one vehicle). The world owns the clock (the one frame loop, :mod:`simulator.frame_loop`, which
flies a solo vehicle as a world of one): at each control frame it publishes all N states, then waits for all N
answers, then advances all N plants; so no vehicle runs ahead of another, and each one sees
the same sequence of states, commands and noise rows as its solo run (``heli-sim --sysid K`` with that vehicle's
seed and scenario): the world adds no cross-talk.

A silent autopilot stops the whole world: simulated time stands still for every vehicle while its line re-sends
(the messages name that vehicle's line, :meth:`Simulator.link`), and ``--max-silent`` of it stops the world with
exit status 3 naming the line. A lost vehicle ends the world's run too (exit ``EXIT_LOST``, the message naming
the vehicle). ``--speed`` paces the world once, and the real-time factor is the world's: NAMED_VALUE_FLOAT ``rtf``
and ``rtf_run`` on every vehicle's key carry the same figure. The summary line gives each vehicle's counters and
the world's (frames, wall seconds, rtf, vehicle-seconds per wall second, the stepping thread's CPU per frame).
"""

from __future__ import annotations

import sys

from helisitl.core import fleet as fleet_mod
from helisitl.protocol.constants import EXIT_LOST, SIM_COMPID
from helisitl.transport import bus as busmod
from helisitl.transport.local_line import pin_main_thread

from .frame_loop import SilentAutopilot, VehicleLost, fly
from .vehicle import Simulator


class World:
    """N simulators on one clock (module doc); ``sims`` in system-id order, one scenario's rates."""

    def __init__(self, sims: list[Simulator], speed: float | None = None):
        if not sims:
            raise ValueError("a world needs at least one vehicle")
        rates = {(s.sc.dt_us, s.sc.control_every) for s in sims}
        if len(rates) != 1:
            raise ValueError(f"the vehicles of one world share the plant step and control rate, got {rates}")
        self.sims, self.speed = sims, speed
        keys = {key for s in sims for key in s.known_controls}
        for sim in sims:  # the world's own autopilots are no foreign senders to each other's plants
            sim.known_controls = set(keys)
        self.summary: dict = {}
        self.lost: Simulator | None = None  # the vehicle whose loss ended the run

    @property
    def sysids(self) -> list[int]:
        return [s.bus.sysid for s in self.sims]

    def wait_for_autopilots(self, timeout_s: float) -> None:
        """Every vehicle's autopilot beats and its lockstep line links (each within ``timeout_s``)."""
        for sim in self.sims:
            sim.wait_for_autopilot(timeout_s)

    def run(self, duration: float, progress=None) -> dict:
        """Fly the world for ``duration`` simulated seconds (the one frame loop, :func:`simulator.frame_loop.fly`);
        returns {sysid: counters, "world": summary}."""
        try:
            out, self.summary = fly(self.sims, duration, self.speed, progress)
        except VehicleLost as exc:
            self.lost = next((s for s in self.sims if s.bus.sysid == exc.sysid), None)
            raise
        out["world"] = self.summary
        return out


def summary_line(counters: dict) -> str:
    """``heli-sim``'s last line: each vehicle's counters, then the world's."""
    parts = [f"vehicle {sysid}: " + ", ".join(f"{v} {k}" for k, v in c.items())
             for sysid, c in counters.items() if sysid != "world"]  # fmt: skip
    parts.append("world: " + ", ".join(f"{v} {k}" for k, v in counters["world"].items()))
    return "; ".join(parts)


def main_world(a, sc, duration: float, seed: int) -> int:
    """``heli-sim`` with ``--vehicles N`` or a scenario's fleet tables (``a``: its parsed arguments)."""
    try:
        specs = fleet_mod.fleet_of(sc, a.vehicles)
        if a.sysid != 1 and not (len(specs) == 1 and specs[0].sysid == a.sysid):
            raise ValueError("--sysid: a world's system ids come from --vehicles (1..N) or its [[fleet.vehicle]]")
        scenarios = {s.sysid: fleet_mod.for_vehicle(sc, s) for s in specs}
        seeds = {s.sysid: fleet_mod.vehicle_seed(seed, s) for s in specs}
    except ValueError as exc:
        print(f"heli-sim: {exc}", file=sys.stderr)
        return 2
    config = busmod.config_from_args(a)
    deadline_s = None if a.deadline is None else a.deadline / 1e3
    buses = []
    try:
        sims = []
        for spec in specs:
            bus = busmod.Bus(a.run_id, sysid=spec.sysid, compid=SIM_COMPID, name="sim", config=config)
            buses.append(bus.__enter__())
            sims.append(Simulator(scenarios[spec.sysid], seeds[spec.sysid], bus, resend_s=a.resend,
                                  max_silent=a.max_silent, drop_state=a.drop_state, deadline_s=deadline_s))  # fmt: skip
        world = World(sims, speed=a.speed)
        return _fly(world, buses[0], a, duration)
    finally:
        for bus in reversed(buses):
            bus.__exit__(None, None, None)


def _fly(world: World, bus, a, duration: float) -> int:
    try:
        if a.wait_autopilot > 0:
            world.wait_for_autopilots(a.wait_autopilot)
        pin_main_thread()  # the sessions are open: their threads stay off the pair's CPU
        counters = world.run(duration)
    except SilentAutopilot as exc:
        print(f"heli-sim: stopped: {exc}", file=sys.stderr)
        bus.log(f"stopped the world of vehicles {world.sysids}: {exc}", 40)
        return 3
    except VehicleLost as exc:
        lost = world.lost or world.sims[0]
        print(f"heli-sim: vehicle {lost.bus.sysid}: {exc}", file=sys.stderr)
        lost.bus.log(str(exc), 50)
        return EXIT_LOST
    except KeyboardInterrupt:
        return 130
    line = summary_line(counters)
    for sim in world.sims:
        sim.bus.log("finished: " + ", ".join(f"{v} {k}" for k, v in counters[sim.bus.sysid].items()))
    bus.log(f"world finished: {line}")
    print(f"heli-sim: {line}")
    return 0
