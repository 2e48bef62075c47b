"""A run's plan: what each child process runs, with which environment, in which order, and the run's metadata.

``heli-sitl run`` (:mod:`.launcher`) and the test harness (:mod:`helisitl.testing.harness`) fly the same
processes the same way; the plan is the one place that says how (a value, built from the run's options
without starting anything, so a test can read it). The bring-up order is the order of :attr:`RunPlan.children`:
the recorder first (it must hear everything), then the autopilot (the scenario is loaded into it), the
simulator last (its first step starts the clock). A fleet in one world (``vehicles``: their system ids) has one
autopilot per vehicle, ``autopilot-K`` with ``--sysid K``, and one simulator, ``heli-sim --vehicles N``
(:mod:`simulator.world`).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from helisitl.logs.recorder import collect_run_metadata
from helisitl.transport import bus as busmod

RECORDER, AUTOPILOT, SIMULATOR, LIVE = "recorder", "autopilot", "simulator", "live"
LOCKSTEP_PAIR = (SIMULATOR, AUTOPILOT)  # strictly alternating: the stall watch and the CPU placement treat them as one


def member_name(role: str, sysid: int) -> str:
    """A fleet's per-vehicle process: ``autopilot-2`` (and a test fleet's ``simulator-2``)."""
    return f"{role}-{sysid}"


def in_lockstep(name: str) -> bool:
    """A child of the lockstep: the simulator, the autopilot, or one vehicle's (``autopilot-K``). A world's
    autopilots join the pair's CPU (:mod:`.placement`) with the world: the N answers of a frame are computed
    one after another there rather than two at a time, but nothing migrates and the recorder keeps the other
    CPU; measured small (2 vehicles, 6 s, on a machine loaded 4-6 by others) pinned x5.05 and x1.75, unpinned
    (``--no-pin``) x1.47 and x1.42: no gain from spreading them, within a noisy spread; bench/fleet.py
    ``--no-pin`` measures it again on a quiet machine."""
    return name.partition("-")[0] in LOCKSTEP_PAIR


@dataclasses.dataclass(frozen=True)
class ChildSpec:
    """One child: ``python -m helisitl.run.guard MODULE ARGS...`` with ``env`` added to the parent's."""

    name: str
    argv: tuple[str, ...]  # the module, then its arguments
    env: tuple[tuple[str, str], ...] = ()


@dataclasses.dataclass(frozen=True)
class RunPlan:
    run_id: str
    port: int  # the hub's loopback TCP port: the children join it
    log: Path
    hub_name: str  # the bus name of the process that owns the hub: the recorder finishes its log when it leaves
    metadata: dict[str, str]
    children: tuple[ChildSpec, ...]  # in bring-up order

    def child(self, name: str) -> ChildSpec:
        for spec in self.children:
            if spec.name == name:
                return spec
        raise KeyError(f"no child {name!r} in the plan (it has {', '.join(c.name for c in self.children)})")


def member_args(run_id: str, port: int) -> list[str]:
    """The arguments of a process that joins the run's hub."""
    return ["--run-id", run_id, *busmod.BusConfig.member(port).to_args()]


def run_metadata(sc, scenario_arg: str, *, seed: int, duration: float, speed: float | None, controller: str,
                 **extra) -> dict[str, str]:  # fmt: skip
    """The run's metadata record (the log's ``heli-sitl.run``): what was flown, how, and with which code."""
    return collect_run_metadata(scenario=scenario_arg, seed=seed, duration=duration,
                                mode="lockstep" if speed is None else f"speed {speed}",
                                thrust_fullscale=sc.gains.thrust_fullscale,
                                torque_fullscale=sc.gains.torque_fullscale, dt=sc.control_dt_us * 1e-6,
                                plant_dt=sc.dt, control_rate_hz=sc.control_rate_hz, controller=controller,
                                **extra)  # fmt: skip


def simulator_args(scenario_arg: str, *, duration: float, seed: int, speed: float | None = None,
                   deadline_ms: float | None = None, extra: tuple[str, ...] = ()) -> list[str]:  # fmt: skip
    args = ["--scenario", scenario_arg, "--duration", repr(duration), "--seed", str(seed)]
    if speed is not None:
        args += ["--speed", repr(speed)]
    if deadline_ms is not None:
        args += ["--deadline", repr(deadline_ms)]
    return [*args, *extra]


def plan_run(sc, scenario_arg: str, *, run_id: str, port: int, log: Path, duration: float, seed: int,
             speed: float | None = None, controller: str | None = None, metadata: dict[str, str],
             hub_name: str = "launcher", deadline_ms: float | None = None, sim_args: tuple[str, ...] = (),
             autopilot_args: tuple[str, ...] = (), env: dict[str, str] | None = None,
             pair_env: dict[str, str] | None = None, others_env: dict[str, str] | None = None,
             live: tuple[str, ...] | None = None, log_split: str | None = None,
             line: str = "auto", vehicles: tuple[int, ...] | None = None) -> RunPlan:  # fmt: skip
    """The plan of one run. ``controller``: the autopilot's ``--controller`` (None: the scenario's);
    ``env``: for every child (e.g. the bus signing key), ``pair_env`` / ``others_env`` on top of it for the
    lockstep pair / the others (the CPU placement); ``live``: the arguments of a live view (``heli-gcs live``:
    one more ground-side reader, started before the simulator, off the pair's CPU), None for none; ``log_split``:
    the recorder's ``--split`` (a set of parts, :mod:`helisitl.logs.parts`), None for one file; ``line``: the
    pair's ``--line`` (:mod:`helisitl.transport.local_line`); ``vehicles``: a world of these system ids (module doc),
    None for one vehicle."""
    member = member_args(run_id, port)
    if line != "auto":
        member = [*member, "--line", line]
    common = dict(env or {})

    def spec(name: str, argv: list[str]) -> ChildSpec:
        extra = pair_env if in_lockstep(name) else others_env
        return ChildSpec(name, tuple(argv), tuple({**common, **(extra or {})}.items()))

    chosen = ["--controller", controller] if controller else []
    viewer = (spec(LIVE, ["gcs.live.process", *member, *live]),) if live else ()
    pilot = ["autopilot.process", "--scenario", scenario_arg, *autopilot_args, *chosen, *member]
    if vehicles is None:
        pilots = (spec(AUTOPILOT, pilot),)
    else:
        pilots = tuple(spec(member_name(AUTOPILOT, k), [*pilot, "--sysid", str(k)]) for k in vehicles)
        sim_args = (*sim_args, "--vehicles", str(len(vehicles)))
    return RunPlan(run_id, port, log, hub_name, metadata, (
        spec(RECORDER, ["helisitl.logs.logcli", "record", *member, "--out", str(log), "--meta-json",
                        json.dumps(metadata), "--stop-when-gone", hub_name,
                        *(["--split", log_split] if log_split else [])]),
        *pilots,
        *viewer,
        spec(SIMULATOR, ["simulator.process", *simulator_args(scenario_arg, duration=duration, seed=seed, speed=speed,
                                                              deadline_ms=deadline_ms, extra=sim_args), *member]),
    ))  # fmt: skip
