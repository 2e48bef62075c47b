"""A fleet for tests: N vehicles (system ids 1..N) flying on one isolated bus, one recorder, a ground station
for each and for all (:class:`gcs.Fleet`), and the UDP bridge a client such as MAVProxy attaches to.

A :class:`HeliFleet` flies N independent simulator + autopilot pairs on the same run id (not the one world of
``heli-sitl run --vehicles N``, :mod:`simulator.world`, whose default pattern moves vehicle K (K - 1) x 5 m east:
the fleet tests here fly every vehicle at the scenario's own place), each pair in its own lockstep (``heli-sim
--sysid K``, ``heli-autopilot --sysid K``, the seed + K - 1: each its own noise), brought up as a
:class:`~helisitl.testing.harness.HeliRun` brings up its one pair (the run plan, the supervisor, the scenario loaded
over MAVLink, armed, flying), with one
recorder for all. What a test sees does not depend on that: ``n``, ``sysids``, ``vehicles`` (sysid ->
gcs.Vehicle), ``fleet`` (gcs.Fleet), ``run_id``, ``endpoint``/``url`` (the bus), ``udp()`` and
``udp_per_vehicle()`` (the bridge's client URLs), ``log_path``, ``metrics(sysid)``, ``fly_until(t)``.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

from gcs import Fleet
from gcs.transport import BusTransport
from helisitl.protocol.constants import EXIT_LOST
from helisitl.run.bringup import AUTOPILOT_UP_S, heard_heartbeat, load_scenario, wait_for_recorder
from helisitl.run.plan import AUTOPILOT, RECORDER, SIMULATOR, ChildSpec
from helisitl.run.supervisor import FINISHED, STOP_S, ChildFailed, Supervisor

from .clients import free_udp_port
from .harness import CLOCK_UP_S, HUB_NAME, WATCH_S, RunFailed, Sitl, TracedVehicle, log_metrics, plan_of
from .options import Options

MAX_VEHICLES = 16  # a test machine's sanity limit: each vehicle is two processes


def member_name(role: str, sysid: int) -> str:
    """A vehicle's process in the supervisor: ``autopilot-2``, ``simulator-2``."""
    return f"{role}-{sysid}"


class HeliFleet(Sitl):
    """N vehicles on one run's bus, flying (module doc)."""

    def __init__(self, tag: str, directory: Path, options: Options, n: int):
        if not 1 <= n <= MAX_VEHICLES:
            raise ValueError(f"a fleet of 1..{MAX_VEHICLES} vehicles, not {n}")
        super().__init__(tag, directory)
        from helisitl.run import scenario as scenario_mod

        self.n, self.options = n, options
        self.scenario = scenario_mod.load(options.scenario)
        self.log_path = directory / "fleet.mcap"
        self.supervisor = Supervisor(directory)
        self.vehicles: dict[int, TracedVehicle] = {}
        self.fleet: Fleet | None = None
        self.bridges: dict[str, object] = {}  # "all": the one port serving every vehicle
        self.per_vehicle: dict[int, object] = {}  # sysid -> the bridge of its own port
        self._bus = None
        self._looked = 0.0
        self.stopped = False

    @property
    def sysids(self) -> list[int]:
        return list(range(1, self.n + 1))

    @property
    def endpoint(self) -> str:
        """The bus endpoint a process or ``heli-gcs --connect`` joins."""
        return f"tcp/127.0.0.1:{self.port}"

    @property
    def url(self) -> str:
        """The ground station's URL of this run's bus (``heli-gcs --connect``, ``Fleet.connect``)."""
        return f"zenoh:{self.run_id}@{self.endpoint}"

    def plan(self, sysid: int):
        """Vehicle ``sysid``'s run plan (the launcher's, its processes named ``autopilot-K``, ``simulator-K``)."""
        ids = ("--sysid", str(sysid))
        plan = plan_of(self.options, self.scenario, self.run_id, self.port, self.log_path, seed_offset=sysid - 1,
                       sim_args=ids, autopilot_args=ids)  # fmt: skip
        named = tuple(spec if spec.name == RECORDER else _renamed(spec, sysid) for spec in plan.children)
        return dataclasses.replace(plan, children=named)

    # -- life cycle -------------------------------------------------------------------------
    def open(self) -> HeliFleet:
        plans = {sysid: self.plan(sysid) for sysid in self.sysids}
        self._bus = self.bus(name=HUB_NAME)
        self._bus.__enter__()
        for sysid in self.sysids:
            transport = BusTransport(self._bus, sysid, extra=("HELI_CTRL_POS",))
            self.vehicles[sysid] = TracedVehicle(transport, sysid, wall_factor=6.0, wall_grace=30.0)
        self.fleet = Fleet.on_bus(self._bus, vehicles=self.vehicles)
        try:
            wait_for_recorder(self._bus, self.supervisor.start(plans[1].child(RECORDER)))
            # the first vehicle alone, then the others together: on a fresh checkout the first of each process
            # compiles the hot path into numba's cache (a minute or more) and the others load it; N compiling at
            # once on two cores took each beyond its start-up bound
            first, rest = list(plans)[:1], list(plans)[1:]
            for group in (first, rest):
                self._start_autopilots(group, plans)
            for group in (first, rest):
                for sysid in group:
                    name = member_name(SIMULATOR, sysid)
                    self.supervisor.finished[name] = FINISHED[SIMULATOR]
                    self.supervisor.start(plans[sysid].child(name))
                self._wait_wall(lambda g=group: all(self.vehicles[s].time() is not None for s in g),
                                f"simulated clock of vehicles {group}", CLOCK_UP_S)  # fmt: skip
        except ChildFailed as exc:
            raise RunFailed(str(exc)) from None
        return self

    def _start_autopilots(self, sysids: list[int], plans) -> None:
        """Start these vehicles' autopilots together; each up, loaded and armed before any clock."""
        for sysid in sysids:
            self.supervisor.start(plans[sysid].child(member_name(AUTOPILOT, sysid)))
        for sysid in sysids:
            vehicle = self.vehicles[sysid]
            self.supervisor.wait(lambda v=vehicle: heard_heartbeat(v), f"autopilot {sysid}'s HEARTBEAT",
                                 AUTOPILOT_UP_S)  # fmt: skip
            if self.options.fly:
                load_scenario(vehicle, self.scenario)
                vehicle.action.arm()
                vehicle.action.set_mode("trajectory")

    def _wait_wall(self, predicate, what: str, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for v in self.vehicles.values():
                v.pump()
            if predicate():
                return
            self.check()
            time.sleep(0.02)
        raise RunFailed(f"no {what} within {timeout:g} s of wall time")

    def check(self) -> None:
        """RunFailed if a process of the fleet has exited (a simulator may finish) or is stopped."""
        self._looked = time.monotonic()
        try:
            self.supervisor.check(self._looked)
        except ChildFailed as exc:
            raise RunFailed(str(exc)) from None

    def close(self) -> None:
        """Stop every process (the simulators first, the recorder last: the log is finished), always."""
        if self.stopped:
            return
        self.stopped = True
        try:
            for bridge in (*self.bridges.values(), *self.per_vehicle.values()):
                bridge.close()
            self.supervisor.stop_in_reverse(STOP_S)
            if self.fleet is not None:
                self.fleet.close()
        finally:
            super().close()
            if self._bus is not None:
                self._bus.__exit__(None, None, None)

    # -- clients ----------------------------------------------------------------------------
    def udp(self) -> str:
        """The URL a client uses for the bridge serving every vehicle on one port (``udpout:127.0.0.1:PORT``)."""
        if "all" not in self.bridges:
            from helisitl.transport.bridge import start_bridge

            port = free_udp_port()
            self.bridges["all"] = start_bridge(self._bus, f"udpin:127.0.0.1:{port}", vehicle_sysids=self.sysids)
        return f"udpout:127.0.0.1:{self.bridges['all'].port}"

    def udp_per_vehicle(self, base_port: int) -> dict[int, str]:
        """sysid -> the URL of its own port (``base_port`` + sysid - 1, PX4's 14540 + i), one bridge each, opened
        on the first call (a later one returns the same ports, whatever its ``base_port``)."""
        from helisitl.transport.bridges import start_vehicle_bridges

        if not self.per_vehicle:
            self.per_vehicle = start_vehicle_bridges(self._bus, f"udpin:127.0.0.1:{base_port}", self.sysids)
        return {sysid: f"udpout:127.0.0.1:{bridge.port}" for sysid, bridge in self.per_vehicle.items()}

    # -- helpers ----------------------------------------------------------------------------
    def fly_until(self, t_sim: float, timeout_sim: float | None = None) -> None:
        """Until every vehicle's simulated time is ``t_sim``; RunFailed as soon as a process exits or stops."""
        for v in self.vehicles.values():
            limit = timeout_sim if timeout_sim is not None else max(t_sim - (v.time() or 0.0), 0.0) + 10.0

            def reached(x) -> bool:
                if time.monotonic() - self._looked >= WATCH_S:
                    self.check()
                return x.time() is not None and x.time() >= t_sim

            v.wait_until(reached, limit, f"vehicle {v.target[0]}: simulated time {t_sim:g} s")

    def metrics(self, sysid: int) -> dict:
        """Vehicle ``sysid``'s metrics contract so far, from the recorder's log up to its last complete chunk."""
        if sysid not in self.vehicles:
            raise ValueError(f"no vehicle {sysid} in this fleet (system ids {self.sysids})")
        simulator = self.supervisor.children.get(member_name(SIMULATOR, sysid))
        lost = simulator is not None and simulator.poll() == EXIT_LOST
        return log_metrics(self.log_path, self.scenario, lost, sysid)

    def report(self) -> str:
        """What a failure report shows: the processes, each vehicle's last telemetry and STATUSTEXTs."""
        out = [f"run id: {self.run_id}", f"log: {self.log_path}", f"options: {self.options}"]
        out.append("processes: " + ", ".join(f"{n} {c.status()}" for n, c in self.supervisor.children.items()))
        for sysid, v in self.vehicles.items():
            out.append(f"vehicle {sysid} (simulated time {v.time()}):")
            out += ["  " + line for line in [*list(v.telemetry_tail)[-5:], *list(v.status_tail)[-5:]]] or ["  (none)"]
        return "\n".join(out)


def _renamed(spec: ChildSpec, sysid: int) -> ChildSpec:
    return dataclasses.replace(spec, name=member_name(spec.name, sysid))
