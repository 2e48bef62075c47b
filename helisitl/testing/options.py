"""What a test run flies (:class:`Options`) and what it may assert about: the quantities and their units,
the controller names, and the faults heli-sim injects itself. The plugin fills the options from the ini
file, the command line and the marker; the harness and the in-process flight read them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

DEG = 180.0 / math.pi

# quantity -> (message, field, scale to the unit of the bounds: m, m/s, degrees)
QUANTITIES = {
    "X": ("LOCAL_POSITION_NED", "x", 1.0), "Y": ("LOCAL_POSITION_NED", "y", 1.0),
    "Z": ("LOCAL_POSITION_NED", "z", 1.0), "vx": ("LOCAL_POSITION_NED", "vx", 1.0),
    "vy": ("LOCAL_POSITION_NED", "vy", 1.0), "vz": ("LOCAL_POSITION_NED", "vz", 1.0),
    "phi": ("ATTITUDE", "roll", DEG), "theta": ("ATTITUDE", "pitch", DEG), "psi": ("ATTITUDE", "yaw", DEG),
}  # fmt: skip
ALIASES = {"roll": "phi", "pitch": "theta", "yaw": "psi"}

# -- fault injection ------------------------------------------------------------------------
# name -> the simulator's option; any other name (bus/bridge drop, delay, reorder, duplicate, corrupt;
# kill or pause a process) goes to an injector plugin through the pytest hook ``pytest_heli_fault``
# (helisitl.testing.plugin)
SIM_FAULTS = {"drop_state": "--drop-state"}


@dataclass(frozen=True)
class Options:
    """What a run flies; the plugin fills it from the ini file, the command line and the marker."""

    scenario: str = "hover"
    seed: int | None = None  # None: the scenario's
    speed: float | None = None  # None: lockstep
    controller: str | None = None  # None: the autopilot's default
    duration: float = 600.0  # simulated seconds the simulator runs at most (a test usually stops sooner)
    fly: bool = True  # load the scenario's bounds and trajectory, arm, mode trajectory
    faults: tuple[tuple[str, str], ...] = ()  # (name, value), e.g. ("drop_state", "1.0:1.6")
    extra_sim_args: tuple[str, ...] = field(default=())
    extra_autopilot_args: tuple[str, ...] = field(default=())

    def with_(self, **kw) -> Options:
        return replace(self, **kw)


def quantity(name: str) -> str:
    key = ALIASES.get(name.lower(), name)
    for known in QUANTITIES:
        if known.lower() == key.lower():
            return known
    raise ValueError(f"unknown quantity {name!r} (known: {', '.join(QUANTITIES)}, roll, pitch, yaw)")


def bounds_of(bounds: dict) -> dict[str, tuple[float, float]]:
    """``{"z": (-10.5, -9.5)}`` -> ``{"Z": (-10.5, -9.5)}``; ValueError for a missing, unknown or inverted bound."""
    if not bounds:
        raise ValueError("give at least one bound, e.g. Z=(-10.5, -9.5)")
    out = {}
    for name, pair in bounds.items():
        lo, hi = (float(v) for v in pair)
        if not lo <= hi:
            raise ValueError(f"{name}: lower bound {lo} above upper bound {hi}")
        out[quantity(name)] = (lo, hi)
    return out


def controller_names() -> tuple[str, ...]:
    """The controller variants that exist: the registry's names where the autopilot has one, else the
    paper's scheme only."""
    try:
        from autopilot.laws import registry
    except ImportError:
        return ("proposed",)
    return tuple(registry.NAMES)


def check_controller(name: str) -> None:
    """ValueError unless ``name`` is a controller one can fly: shipped, installed (entry point) or
    ``package.module:attribute`` (autopilot.plugins, where the autopilot is installed)."""
    try:
        from autopilot import api, plugins
    except ImportError:
        if name not in controller_names():
            raise ValueError(f"unknown controller {name!r} (known: {', '.join(controller_names())})") from None
        return
    try:
        plugins.resolve(name)
    except (plugins.UnknownController, api.ControllerError) as exc:
        raise ValueError(str(exc)) from None


def controller_overrides(name: str | None) -> dict:
    """The gain keys a controller name sets, for the in-process run."""
    if name in (None, "proposed"):
        return {}
    from autopilot.laws import registry

    return registry.selectors(name)


def fault_args(faults) -> list[str]:
    out = []
    for name, value in faults:
        if name in SIM_FAULTS:
            out += [SIM_FAULTS[name], str(value)]
    return out


def parse_faults(text) -> tuple[tuple[str, str], ...]:
    """'drop_state=1.0:1.6, other=x' (or a dict) -> (('drop_state', '1.0:1.6'), ('other', 'x'))."""
    if not text:
        return ()
    if isinstance(text, dict):
        return tuple((str(k), str(v)) for k, v in text.items())
    out = []
    for part in str(text).replace(";", ",").split(","):
        if not part.strip():
            continue
        name, sep, value = part.partition("=")
        if not sep:
            raise ValueError(f"fault {part.strip()!r}: expected NAME=VALUE, e.g. drop_state=1.0:1.6")
        out.append((name.strip(), value.strip()))
    return tuple(out)


def check_sim_fault(name: str, value: str) -> None:
    if name == "drop_state":
        from simulator.process import parse_window

        parse_window(value)  # argparse.ArgumentTypeError with the reason
