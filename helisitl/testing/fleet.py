"""A fleet for tests: N vehicles (system ids 1..N) flying on one isolated bus, one recorder, a ground station
for each and for all (:class:`gcs.Fleet`), and the UDP bridge a client such as MAVProxy attaches to.

A :class:`HeliFleet` flies them in one world as ``heli-sitl run --vehicles N`` does (:mod:`simulator.world`): one
simulator stepping the N plants on one clock, one autopilot per vehicle (``heli-autopilot --sysid K``; vehicle K's
noise from the seed + K - 1), the first brought up alone (on a fresh checkout it compiles the hot path into numba's
cache; N compiling at once on two cores went past the start-up bound), then the others, each loaded over MAVLink,
armed, flying, as a :class:`~helisitl.testing.harness.HeliRun` brings up its one pair; with one
recorder for all. Every vehicle flies the scenario at its own place (a ``[fleet]`` spacing of zero, in a copy of
the scenario beside the log), not the 5 m pattern of ``--vehicles``: the fleet tests address them alike. What a
test sees: ``n``, ``sysids``, ``vehicles`` (sysid -> gcs.Vehicle), ``fleet`` (gcs.Fleet), ``run_id``,
``endpoint``/``url`` (the bus), ``udp()`` and ``udp_per_vehicle()`` (the bridge's client URLs), ``log_path``,
``metrics(sysid)``, ``fly_until(t)``.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

from gcs import Fleet
from gcs.transport import BusTransport
from helisitl.core.scenario import resolve
from helisitl.protocol.constants import EXIT_LOST
from helisitl.run.bringup import bring_up_fleet
from helisitl.run.plan import SIMULATOR, member_name  # noqa: F401 - member_name: the per-vehicle names, here too
from helisitl.run.supervisor import FINISHED, STOP_S, ChildFailed, Supervisor

from .clients import free_udp_port
from .harness import CLOCK_UP_S, HUB_NAME, WATCH_S, RunFailed, Sitl, TracedVehicle, log_metrics, plan_of
from .options import Options

MAX_VEHICLES = 16  # a test machine's sanity limit: each vehicle is an autopilot process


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

    def plan(self):
        """The fleet's run plan (the launcher's world: ``autopilot-K`` per vehicle, one ``simulator``)."""
        scenario = self.directory / "fleet-scenario.toml"
        if not scenario.exists():  # the scenario with every vehicle at its own place (module doc)
            text = resolve(self.options.scenario).read_text()
            scenario.write_text(text + "\n[fleet]\nspacing = [0.0, 0.0, 0.0]\n")
        options = dataclasses.replace(self.options, scenario=str(scenario))
        return plan_of(options, self.scenario, self.run_id, self.port, self.log_path, vehicles=tuple(self.sysids))

    # -- life cycle -------------------------------------------------------------------------
    def open(self) -> HeliFleet:
        plan = self.plan()
        self._bus = self.bus(name=HUB_NAME)
        self._bus.__enter__()
        for sysid in self.sysids:
            transport = BusTransport(self._bus, sysid, extra=("HELI_CTRL_POS",))
            self.vehicles[sysid] = TracedVehicle(transport, sysid, wall_factor=6.0, wall_grace=30.0)
        self.fleet = Fleet.on_bus(self._bus, vehicles=self.vehicles)
        try:
            bring_up_fleet(plan, self.supervisor, self._bus, self.vehicles, dict.fromkeys(self.sysids, self.scenario),
                           fly=self.options.fly)  # fmt: skip
            self.supervisor.finished[SIMULATOR] = FINISHED[SIMULATOR]
            self.supervisor.start(plan.child(SIMULATOR))
            self._wait_wall(lambda: all(v.time() is not None for v in self.vehicles.values()),
                            f"simulated clock of vehicles {self.sysids}", CLOCK_UP_S)  # fmt: skip
        except ChildFailed as exc:
            raise RunFailed(str(exc)) from None
        return self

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
        simulator = self.supervisor.children.get(SIMULATOR)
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
