"""``heli-autopilot``'s command line: the arguments, and the scenario, gains and references they select.

Every check that can refuse a command line is made here, before the process joins the bus: an unknown
scenario or controller, a ground station id that is the vehicle's own, a controller rate at which the
gains' filters would not be stable (the scenario's own rate was checked by :func:`gains.from_scenario`).
"""

from __future__ import annotations

import argparse

from helisitl.core import scenario as scenario_mod
from helisitl.protocol.constants import GCS_SYSID
from helisitl.transport import bus as busmod

from . import plugins
from .laws import gains as gains_mod
from .laws import registry
from .services import reference_table as refs_mod
from .services.telemetry import DEFAULT_ORIGIN


class UsageError(ValueError):
    """A command line the autopilot cannot fly with: the message says why."""


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="heli-autopilot", description="the autopilot process")
    ap.add_argument(
        "--scenario",
        default="paper",
        help="shipped name or TOML file: vehicle, gains, limits, "
        "and the initial boundaries (the trajectory comes over MAVLink unless --scenario-trajectory)",
    )
    ap.add_argument("--scenario-trajectory", action="store_true", help="also fly the scenario's trajectory")
    ap.add_argument(
        "--controller",
        help="the controller to fly: "
        + ", ".join(registry.NAMES)
        + ", an installed one (heli-sitl controllers) or package.module:attribute (default: the scenario's)",
    )
    ap.add_argument("--controller-budget", type=float, metavar="MS",
                    help="wall milliseconds a user's controller's step may take; a later one holds the last command "
                    "for its frame, said and counted (default: the control period)")  # fmt: skip
    ap.add_argument("--sysid", type=int, default=1)
    ap.add_argument("--rate", type=float, help="controller rate in Hz (default: the scenario's [run] control_rate_hz)")
    ap.add_argument("--state-gap", type=float, default=0.1, help="simulated seconds without state -> failsafe")
    ap.add_argument("--gcs-timeout", type=float, default=5.0, help="simulated seconds without GCS heartbeat")
    ap.add_argument("--link-timeout", type=float, metavar="S",
                    help="wall seconds without a state from the simulator, after the first, before the autopilot "
                    "exits naming the link (across hosts; default: wait, as under heli-sitl run)")  # fmt: skip
    ap.add_argument("--gcs-sysid", type=int, default=GCS_SYSID,
                    help="the system id of the ground station whose HEARTBEAT the GCS-loss failsafe watches "
                    "(ArduPilot's SYSID_MYGCS; not the vehicle's own)")  # fmt: skip
    ap.add_argument("--origin", type=float, nargs=3, default=DEFAULT_ORIGIN, metavar=("LAT", "LON", "ALT"))
    ap.add_argument(
        "--mission-local-scale",
        type=float,
        default=0.0,
        choices=(0.0, 1e4, 1e7),
        help="MISSION_ITEM_INT local-frame x/y scale: 1e4 (the spec), 1e7 (MAVProxy, QGC) or "
        "0 = decide per upload (default)",
    )
    busmod.add_bus_arguments(ap)
    return ap


def resolve(a: argparse.Namespace):
    """(scenario, gains, references) of the parsed arguments ``a``; :class:`UsageError` if they do not fit."""
    try:
        sc = scenario_mod.parse_file(a.scenario)
        gains = gains_mod.from_scenario(sc, controller=a.controller)
        plugins.check_scenario(sc, a.controller)  # a user's controller: it loads, its table fits
    except scenario_mod.ScenarioError as exc:
        raise UsageError(str(exc)) from None
    if a.gcs_sysid == a.sysid or not 1 <= a.gcs_sysid <= 255:
        raise UsageError(f"--gcs-sysid {a.gcs_sysid}: a system id 1..255 other than the vehicle's")
    if a.link_timeout is not None and not 0 < a.link_timeout < float("inf"):
        raise UsageError(f"--link-timeout must be a positive number of seconds, got {a.link_timeout}")
    if a.rate is not None and not a.rate > 0:
        raise UsageError("--rate must be positive")
    if a.controller_budget is not None and not 0 < a.controller_budget < float("inf"):
        raise UsageError(f"--controller-budget must be a positive number of milliseconds, got {a.controller_budget}")
    problems = gains_mod.discretisation_problems(gains, 1.0 / a.rate) if a.rate is not None else []
    if problems:
        raise UsageError(f"--rate {a.rate:g} Hz: " + "; ".join(problems))
    refs = refs_mod.References.from_table(refs_mod.reference_table(sc), has_trajectory=a.scenario_trajectory)
    if not a.scenario_trajectory:  # until a trajectory arrives, the trajectory rows hold the start point
        refs.table = refs.held_at(*sc.x0[0:3], sc.x0[8])
    return sc, gains, refs
