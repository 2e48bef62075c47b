"""Scenario files (TOML) parsed into plain data: trajectory, boundaries, disturbances, initial state.

A scenario file has the tables ``[run]``, ``[vehicle]``, ``[initial]``, ``[trajectory]``,
``[bounds]``, ``[disturbance]``, ``[actuators]`` and ``[controller]`` (see
``scenarios/paper.toml``, which documents every key), and for a fleet in one world the optional
``[fleet]`` table with its ``[[fleet.vehicle]]`` tables (:mod:`helisitl.core.fleet`). Signals are text in the form of
:mod:`helisitl.core.signals`; angles are in degrees in the file and radians inside. Shipped
scenarios are found by name (``paper``, ``hover``); anything else is a path.

Every problem raises :class:`ScenarioError` naming the file, the key and what is wrong; an
unknown key is an error too, so that a typo never silently falls back to a default. Limits (hostile files must
fail clearly, not exhaust memory):
a file of at most ``MAX_FILE_BYTES``, TOML nested no deeper than the parser manages; every number
finite, within the range of ``LIMITS`` (positive where a zero or a sign makes no sense), a duration of
at most ``MAX_DURATION_S`` and ``MAX_STEPS`` plant steps; signals within the limits of
:mod:`helisitl.core.signals`; each boundary's lower signal below its upper one at every time, exactly
(from the amplitudes, :func:`helisitl.core.signals.value_range`; no sampling, so nothing is allocated
per second of the run).

This module knows neither core: each core builds its own parameters from the parsed data
(``simulator.params.from_scenario``, ``autopilot.laws.gains.from_scenario``), so heli-sim never loads
the controller and heli-autopilot never loads the plant; :mod:`helisitl.run.scenario` assembles both.
The ``[controller]`` table is passed on as it is, checked by ``autopilot.laws.gains.from_scenario``; so is
the ``[run] controller`` name (``controller_name``), which ``autopilot.laws.registry`` resolves there.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .signals import MAX_MAGNITUDE, Signal, SignalError, parse, value_range

SHIPPED = Path(__file__).parent.parent / "scenarios"
POSITION_AXES = ("X", "Y", "Z")
ANGLE_AXES = ("phi", "theta", "psi")
AXES = POSITION_AXES + ANGLE_AXES
DEG = math.pi / 180.0
# defaults of the [actuators] table (N, N m); the full-scale values normalise HIL_ACTUATOR_CONTROLS
ACTUATOR_DEFAULTS = {"thrust_max": 40000.0, "torque_max": 20000.0, "thrust_fullscale": 40000.0,
                     "torque_fullscale": 20000.0}  # fmt: skip
# the [run] controller default, the paper's scheme (autopilot.laws.registry.DEFAULT: the registry is not
# imported here, this module knows neither core)
DEFAULT_CONTROLLER = "proposed"

MAX_FILE_BYTES = 1 << 20  # a scenario is a few kB of text
MAX_DURATION_S = 86_400.0  # one simulated day; the in-process loop keeps every frame in memory
MAX_STEPS = 10**9  # plant steps in a run (duration / dt)
MAX_SEED = 2**63 - 1  # TOML's own integer range
# (low, high) of the numeric keys, inclusive; SI units as in the file (degrees where the key says so)
LIMITS = {
    "run.dt": (1e-6, 0.1),
    "vehicle.mass": (1e-3, 1e6),  # kg
    "vehicle.inertia": (1e-6, 1e8),  # kg m^2
    "vehicle.g": (1e-3, 100.0),  # m/s^2
    "initial.position": (-MAX_MAGNITUDE, MAX_MAGNITUDE),  # m, as a signal may reach
    "initial.velocity": (-1e3, 1e3),  # m/s
    "initial.attitude_deg": (-180.0, 180.0),  # theta further within +-90 (H(Omega) is singular there)
    "initial.rates_deg": (-3600.0, 3600.0),  # deg/s
    "disturbance.gv": (-1e3, 1e3),
    "disturbance.gmu": (-1e3, 1e3),
    "actuators": (1e-3, 1e9),  # N, N m
}

_TABLES = {
    "run": {"name", "description", "duration", "dt", "seed", "controller", "control_rate_hz"},
    "vehicle": {"mass", "inertia", "g", "uncertainty"},
    "initial": {"position", "velocity", "attitude_deg", "rates_deg"},
    "trajectory": {"X", "Y", "Z", "psi"},
    "bounds": set(AXES),
    "disturbance": {"d1", "d2", "gv", "gmu"},
    "actuators": {"thrust_max", "torque_max", "thrust_fullscale", "torque_fullscale"},
    "controller": None,  # any key here; autopilot.laws.gains.from_scenario checks them
    "fleet": {"vehicle", "spacing"},  # a fleet in one world (fleet.py: [[fleet.vehicle]], not [[vehicle]])
}
_CONTROLLER_FROM_OTHER_TABLES = {"mass", "jx", "jy", "jz", "g", "gv", "gmu", "thrust_max", "torque_max",
                                 "thrust_fullscale", "torque_fullscale"}  # fmt: skip


class ScenarioError(ValueError):
    """A scenario that cannot be used; the message names file, key and problem."""


def control_steps(rate_hz: float, dt: float, key: str = "run.control_rate_hz") -> int:
    """Plant steps per control frame for a controller at ``rate_hz``: it must divide the plant rate 1/dt
    into whole steps (the one check of ``[run] control_rate_hz``, the parser's and ``with_control_rate``'s)."""
    if isinstance(rate_hz, bool) or not isinstance(rate_hz, int | float) or not math.isfinite(rate_hz) or rate_hz <= 0:
        raise ScenarioError(f"{key}: must be a positive number of Hz, got {rate_hz!r}")
    steps = 1.0 / (rate_hz * dt)
    every = int(round(steps))
    if every < 1 or abs(steps - every) > 1e-9 * steps:
        raise ScenarioError(f"{key}: must divide the plant rate {1 / dt:g} Hz into whole steps "
                            f"(e.g. {1 / dt:g}, {0.5 / dt:g}, {0.25 / dt:g}), got {rate_hz:g}")  # fmt: skip
    return every


@dataclass
class ScenarioData:
    """A parsed scenario file: plain values, no core's parameter types."""

    name: str
    source: str
    description: str
    duration: float
    dt: float
    seed: int
    x0: np.ndarray  # plant state at t = 0 (12)
    trajectory: dict[str, Signal]  # X, Y, Z, psi (SI units, rad)
    lower: dict[str, Signal]  # per axis (SI units, rad)
    upper: dict[str, Signal]
    mass: float  # nominal (the controller's model; the true plant is ``uncertainty`` heavier, E22)
    inertia: list[float]  # nominal jx, jy, jz
    g: float
    uncertainty: float
    d1: np.ndarray  # (3, SIGNAL_WIDTH) signal rows
    d2: np.ndarray
    gv: list[float]
    gmu: list[float]
    actuators: dict[str, float]  # thrust_max, torque_max, thrust_fullscale, torque_fullscale
    controller: dict  # the [controller] table as written
    raw: dict = field(repr=False, default_factory=dict)
    # [run] controller: a name of autopilot.laws.registry (checked there, by autopilot.laws.gains.from_scenario)
    controller_name: str = DEFAULT_CONTROLLER
    # the controller runs at plant steps k with k % control_every == 0 ([run] control_rate_hz;
    # 1: every plant step); the plant holds that command for control_every steps
    control_every: int = 1
    fleet: list = field(default_factory=list)  # the [[fleet.vehicle]] tables (helisitl.core.fleet.VehicleSpec)
    fleet_spacing: tuple = (0.0, 5.0, 0.0)  # m: vehicle i's default offset is (i - 1) times this (fleet.py)

    @property
    def dt_us(self) -> int:
        return int(round(self.dt * 1e6))

    @property
    def control_dt_us(self) -> int:
        """The controller's period in microseconds (one control frame)."""
        return self.control_every * self.dt_us

    @property
    def control_rate_hz(self) -> float:
        return 1e6 / self.control_dt_us


def resolve(name_or_path: str) -> Path:
    """A shipped scenario name or a path to a TOML file."""
    candidate = SHIPPED / f"{name_or_path}.toml"
    if "/" not in name_or_path and not name_or_path.endswith(".toml") and candidate.exists():
        return candidate
    path = Path(name_or_path)
    if not path.exists():
        shipped = ", ".join(sorted(p.stem for p in SHIPPED.glob("*.toml")))
        raise ScenarioError(f"{name_or_path}: no such scenario file (shipped scenarios: {shipped})")
    return path


def parse_file(name_or_path: str) -> ScenarioData:
    """The scenario file ``name_or_path`` (a shipped name or a path), parsed into plain data."""
    path = resolve(name_or_path)
    try:
        with path.open("rb") as f:
            data = f.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read: {exc}") from None
    if len(data) > MAX_FILE_BYTES:
        raise ScenarioError(f"{path}: larger than {MAX_FILE_BYTES} bytes: not a scenario file")
    try:
        raw = tomllib.loads(data.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{path}: not UTF-8 text: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from None
    except RecursionError:  # tomllib recurses per nesting level of arrays and inline tables
        raise ScenarioError(f"{path}: not valid TOML: arrays or inline tables nested too deeply") from None
    return from_dict(raw, str(path))


def from_dict(raw: dict, source: str = "<scenario>") -> ScenarioData:
    return _Reader(raw, source).scenario()


load = parse_file  # the older name; ``helisitl.run.scenario.load`` is the scenario ready to fly


class _Reader:
    def __init__(self, raw: dict, source: str):
        self.raw, self.source = raw, source

    def fail(self, key: str, problem: str):
        raise ScenarioError(f"{self.source}: {key}: {problem}")

    def table(self, name: str, required: bool = True) -> dict:
        value = self.raw.get(name)
        if value is None:
            if required:
                self.fail(f"[{name}]", "missing table")
            return {}
        if not isinstance(value, dict):
            self.fail(f"[{name}]", "must be a table")
        unknown = set(value) - (_TABLES[name] or set(value))
        if unknown:
            self.fail(f"{name}.{sorted(unknown)[0]}", f"unknown key (allowed: {', '.join(sorted(_TABLES[name]))})")
        return value

    def number(self, table: dict, tname: str, key: str, default=None, positive=False, limits=None) -> float:
        value = table.get(key, default)
        if value is None:
            self.fail(f"{tname}.{key}", "missing")
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            self.fail(f"{tname}.{key}", f"must be a finite number, got {value!r}")
        if positive and value <= 0:
            self.fail(f"{tname}.{key}", f"must be positive, got {value!r}")
        self.within(f"{tname}.{key}", value, limits or LIMITS.get(f"{tname}.{key}"))
        return float(value)

    def within(self, key: str, value, limits) -> None:
        if limits is not None and not limits[0] <= value <= limits[1]:
            self.fail(key, f"must lie in [{limits[0]:g}, {limits[1]:g}], got {value!r}")

    def vector(self, table: dict, tname: str, key: str, default=None, n=3) -> list[float]:
        value = table.get(key, default)
        if value is None:
            self.fail(f"{tname}.{key}", "missing")
        if not isinstance(value, list) or len(value) != n:
            self.fail(f"{tname}.{key}", f"must be a list of {n} numbers, got {value!r}")
        out = []
        for v in value:
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                self.fail(f"{tname}.{key}", f"must hold finite numbers, got {v!r}")
            self.within(f"{tname}.{key}", v, LIMITS.get(f"{tname}.{key}"))
            out.append(float(v))
        return out

    def signal(self, value, key: str, scale: float) -> Signal:
        try:
            return parse(value, scale)
        except SignalError as exc:
            self.fail(key, str(exc))

    def scenario(self) -> ScenarioData:
        unknown = set(self.raw) - set(_TABLES)
        if unknown:
            self.fail(f"[{sorted(unknown)[0]}]", f"unknown table (allowed: {', '.join(sorted(_TABLES))})")
        run = self.table("run")
        name = run.get("name", Path(self.source).stem)
        duration = self.number(run, "run", "duration", positive=True)
        try:
            check_duration(duration, "run.duration")
        except ScenarioError as exc:
            raise ScenarioError(f"{self.source}: {exc}") from None
        dt = self.number(run, "run", "dt", 0.001, positive=True)
        if abs(dt * 1e6 - round(dt * 1e6)) > 1e-6:
            self.fail("run.dt", f"must be a whole number of microseconds, got {dt}")
        if duration / dt > MAX_STEPS:
            self.fail("run.duration", f"{duration:g} s at dt = {dt:g} s is more than {MAX_STEPS:g} plant steps")
        control_every = 1  # the controller at every plant step unless [run] control_rate_hz says otherwise
        if "control_rate_hz" in run:
            rate = self.number(run, "run", "control_rate_hz", positive=True)
            try:
                control_every = control_steps(rate, dt, "run.control_rate_hz")
            except ScenarioError as exc:
                raise ScenarioError(f"{self.source}: {exc}") from None
        seed = run.get("seed", 1)
        if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= MAX_SEED:
            self.fail("run.seed", f"must be an integer in [0, 2^63 - 1], got {seed!r}")

        veh = self.table("vehicle")
        mass = self.number(veh, "vehicle", "mass", positive=True)
        inertia = self.vector(veh, "vehicle", "inertia")
        if min(inertia) <= 0:
            self.fail("vehicle.inertia", "must be positive")
        g = self.number(veh, "vehicle", "g", 9.8, positive=True)
        uncertainty = self.number(veh, "vehicle", "uncertainty", 0.1)
        if not -0.5 < uncertainty < 1.0:
            self.fail("vehicle.uncertainty", f"must lie in (-0.5, 1), got {uncertainty}")

        ini = self.table("initial")
        x0 = np.zeros(12)
        x0[0:3] = self.vector(ini, "initial", "position")
        x0[3:6] = self.vector(ini, "initial", "velocity", [0, 0, 0])
        x0[6:9] = np.array(self.vector(ini, "initial", "attitude_deg", [0, 0, 0])) * DEG
        if not abs(x0[7]) < math.pi / 2:
            self.fail("initial.attitude_deg", f"pitch must lie within (-90, 90) deg, got {x0[7] / DEG:g}")
        x0[9:12] = np.array(self.vector(ini, "initial", "rates_deg", [0, 0, 0])) * DEG

        traj = self.table("trajectory")
        trajectory = {}
        for axis in ("X", "Y", "Z", "psi"):
            if axis not in traj:
                self.fail(f"trajectory.{axis}", "missing")
            trajectory[axis] = self.signal(traj[axis], f"trajectory.{axis}", DEG if axis == "psi" else 1.0)

        bounds = self.table("bounds")
        lower, upper = {}, {}
        for axis in AXES:
            entry = bounds.get(axis)
            key = f"bounds.{axis}"
            if not isinstance(entry, dict) or set(entry) != {"lower", "upper"}:
                self.fail(key, "must be a table with exactly 'lower' and 'upper'")
            scale = DEG if axis in ANGLE_AXES else 1.0
            lower[axis] = self.signal(entry["lower"], key + ".lower", scale)
            upper[axis] = self.signal(entry["upper"], key + ".upper", scale)
            self.check_bounds(key, lower[axis], upper[axis])

        dist = self.table("disturbance", required=False)
        d_rows = {}
        for key in ("d1", "d2"):
            value = dist.get(key, [0, 0, 0])
            if not isinstance(value, list) or len(value) != 3:
                self.fail(f"disturbance.{key}", "must be a list of three signals")
            d_rows[key] = np.array([self.signal(v, f"disturbance.{key}[{i}]", 1.0).row()
                                    for i, v in enumerate(value)])  # fmt: skip
        gv = self.vector(dist, "disturbance", "gv", [0, 0, 0, 0, 0], n=5)
        gmu = self.vector(dist, "disturbance", "gmu", [0, 0, 0], n=3)

        act = self.table("actuators", required=False)
        limits = {k: self.number(act, "actuators", k, default, positive=True, limits=LIMITS["actuators"])
                  for k, default in ACTUATOR_DEFAULTS.items()}  # fmt: skip
        if limits["thrust_fullscale"] < limits["thrust_max"] or limits["torque_fullscale"] < limits["torque_max"]:
            self.fail("actuators", "full-scale values must be at least the limits (controls stay within -1..1)")

        ctrl = dict(self.table("controller", required=False))
        for key in sorted(_CONTROLLER_FROM_OTHER_TABLES & set(ctrl)):
            self.fail(f"controller.{key}", "is set from [vehicle], [disturbance] or [actuators], not here")
        from .fleet import read_fleet  # (its own module: the tables of a fleet in one world)

        fleet, spacing = read_fleet(self, self.table("fleet", required=False))
        controller_name = run.get("controller", DEFAULT_CONTROLLER)
        if not isinstance(controller_name, str) or not controller_name:
            self.fail("run.controller", f"must be a controller name (a string), got {controller_name!r}")
        return ScenarioData(name=str(name), source=self.source, description=str(run.get("description", "")),
                            duration=duration, dt=dt, seed=seed, x0=x0, trajectory=trajectory, lower=lower,
                            upper=upper, mass=mass, inertia=inertia, g=g, uncertainty=uncertainty,
                            d1=d_rows["d1"], d2=d_rows["d2"], gv=gv, gmu=gmu, actuators=limits, controller=ctrl,
                            controller_name=controller_name, raw=self.raw, control_every=control_every,
                            fleet=fleet, fleet_spacing=spacing)  # fmt: skip

    def check_bounds(self, key: str, low: Signal, up: Signal):
        gap_min = value_range(*up.minus(low))[0]
        if not gap_min > 0.0:
            self.fail(key, f"lower bound is not below the upper bound at every time: upper - lower falls to "
                           f"{gap_min:g} (the extremes of the amplitudes, for all t)")  # fmt: skip


def check_duration(duration, key: str = "--duration") -> float:
    """``duration`` (s) if it is a finite positive number of at most MAX_DURATION_S, else ScenarioError
    naming ``key`` (the scenario's [run] duration and the command lines' --duration)."""
    if isinstance(duration, bool) or not isinstance(duration, int | float) or not 0 < duration <= MAX_DURATION_S:
        raise ScenarioError(f"{key}: must lie in (0, {MAX_DURATION_S:g}] s, got {duration!r}")
    return float(duration)
