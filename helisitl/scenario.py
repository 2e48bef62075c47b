"""Scenarios as data (TOML): trajectory, boundaries, disturbances, initial state, gains.

A scenario file has the tables ``[run]``, ``[vehicle]``, ``[initial]``, ``[trajectory]``,
``[bounds]``, ``[disturbance]``, ``[actuators]`` and ``[controller]`` (see
``scenarios/paper.toml``, which documents every key). Signals are text in the form of
:mod:`helisitl.signals`; angles are in degrees in the file and radians inside. Shipped
scenarios are found by name (``paper``, ``hover``); anything else is a path.

Every problem raises :class:`ScenarioError` naming the file, the key and what is wrong; an
unknown key is an error too, so that a typo never silently falls back to a default.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from autopilot import gains as gains_mod
from autopilot import registry
from autopilot.controller import REF_LOW, REF_POS_D, REF_PSI_D, REF_SIZE, REF_UP
from simulator.params import PlantParams, make_plant_params

from .signals import SIGNAL_WIDTH, Signal, SignalError, parse

SHIPPED = Path(__file__).parent / "scenarios"
POSITION_AXES = ("X", "Y", "Z")
ANGLE_AXES = ("phi", "theta", "psi")
AXES = POSITION_AXES + ANGLE_AXES
DEG = math.pi / 180.0

_TABLES = {
    "run": {"name", "description", "duration", "dt", "seed", "controller"},
    "vehicle": {"mass", "inertia", "g", "uncertainty"},
    "initial": {"position", "velocity", "attitude_deg", "rates_deg"},
    "trajectory": {"X", "Y", "Z", "psi"},
    "bounds": set(AXES),
    "disturbance": {"d1", "d2", "gv", "gmu"},
    "actuators": {"thrust_max", "torque_max", "thrust_fullscale", "torque_fullscale"},
    "controller": set(gains_mod.FIELDS) | set(gains_mod.ARRAY_FIELDS),
}
_CONTROLLER_FROM_OTHER_TABLES = {"mass", "jx", "jy", "jz", "g", "gv", "gmu", "thrust_max", "torque_max",
                                 "thrust_fullscale", "torque_fullscale"}  # fmt: skip


class ScenarioError(ValueError):
    """A scenario that cannot be used; the message names file, key and problem."""


@dataclass
class Scenario:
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
    plant: PlantParams
    gains: gains_mod.Gains
    raw: dict = field(repr=False, default_factory=dict)
    controller: str = registry.DEFAULT  # a name of autopilot.registry; it has set the gains' selectors

    @property
    def dt_us(self) -> int:
        return int(round(self.dt * 1e6))

    def reference_table(self) -> np.ndarray:
        """The (REF_SIZE, SIGNAL_WIDTH) table the compiled loop evaluates into ``refs``."""
        table = np.zeros((REF_SIZE, SIGNAL_WIDTH))
        for i, axis in enumerate(POSITION_AXES):
            table[REF_POS_D + i] = self.trajectory[axis].row()
        table[REF_PSI_D] = self.trajectory["psi"].row()
        for i, axis in enumerate(AXES):
            table[REF_LOW + i] = self.lower[axis].row()
            table[REF_UP + i] = self.upper[axis].row()
        return table

    def with_gains(self, **overrides) -> Scenario:
        """A copy with some controller parameters changed (ablations, sweeps)."""
        merged = {k: getattr(self.gains, k) for k in self.gains._fields}
        for key in ("hodo_k1", "hodo_k2"):
            merged[key] = list(merged[key][: merged["hodo_order"]])
        merged.update(overrides)
        copy = Scenario(**{f: getattr(self, f) for f in self.__dataclass_fields__})
        copy.gains = gains_mod.from_mapping(merged)
        return copy

    def with_controller(self, name: str) -> Scenario:
        """A copy flying the registered controller ``name`` (proposed, ndo, pid, ...)."""
        try:
            copy = self.with_gains(**registry.selectors(name))
        except registry.UnknownController as exc:
            raise ScenarioError(str(exc)) from None
        copy.controller = name
        return copy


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


def load(name_or_path: str) -> Scenario:
    path = resolve(name_or_path)
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from None
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read: {exc}") from None
    return from_dict(raw, str(path))


def from_dict(raw: dict, source: str = "<scenario>") -> Scenario:
    return _Reader(raw, source).scenario()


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
        unknown = set(value) - _TABLES[name]
        if unknown:
            self.fail(f"{name}.{sorted(unknown)[0]}", f"unknown key (allowed: {', '.join(sorted(_TABLES[name]))})")
        return value

    def number(self, table: dict, tname: str, key: str, default=None, positive=False) -> float:
        value = table.get(key, default)
        if value is None:
            self.fail(f"{tname}.{key}", "missing")
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            self.fail(f"{tname}.{key}", f"must be a finite number, got {value!r}")
        if positive and value <= 0:
            self.fail(f"{tname}.{key}", f"must be positive, got {value!r}")
        return float(value)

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
            out.append(float(v))
        return out

    def signal(self, value, key: str, scale: float) -> Signal:
        try:
            return parse(value, scale)
        except SignalError as exc:
            self.fail(key, str(exc))

    def scenario(self) -> Scenario:
        unknown = set(self.raw) - set(_TABLES)
        if unknown:
            self.fail(f"[{sorted(unknown)[0]}]", f"unknown table (allowed: {', '.join(sorted(_TABLES))})")
        run = self.table("run")
        name = run.get("name", Path(self.source).stem)
        duration = self.number(run, "run", "duration", positive=True)
        dt = self.number(run, "run", "dt", 0.001, positive=True)
        if abs(dt * 1e6 - round(dt * 1e6)) > 1e-6:
            self.fail("run.dt", f"must be a whole number of microseconds, got {dt}")
        seed = run.get("seed", 1)
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            self.fail("run.seed", f"must be a non-negative integer, got {seed!r}")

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
            self.check_bounds(key, lower[axis], upper[axis], duration)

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
        limits = {k: self.number(act, "actuators", k, gains_mod.FIELDS[k], positive=True)
                  for k in ("thrust_max", "torque_max", "thrust_fullscale", "torque_fullscale")}  # fmt: skip
        if limits["thrust_fullscale"] < limits["thrust_max"] or limits["torque_fullscale"] < limits["torque_max"]:
            self.fail("actuators", "full-scale values must be at least the limits (controls stay within -1..1)")

        plant = make_plant_params(mass=mass, inertia=inertia, g=g, d1=d_rows["d1"], d2=d_rows["d2"], gv=gv,
                                  gmu=gmu, thrust_max=limits["thrust_max"], torque_max=limits["torque_max"],
                                  uncertainty=uncertainty)  # fmt: skip
        ctrl = dict(self.table("controller", required=False))
        for key in sorted(_CONTROLLER_FROM_OTHER_TABLES & set(ctrl)):
            self.fail(f"controller.{key}", "is set from [vehicle], [disturbance] or [actuators], not here")
        ctrl.update(mass=mass, jx=inertia[0], jy=inertia[1], jz=inertia[2], g=g, gv=gv, gmu=gmu, **limits)
        controller = run.get("controller", registry.DEFAULT)
        try:
            ctrl.update(registry.selectors(controller))  # the name sets the law, observer and ablation switches
        except (registry.UnknownController, TypeError):
            self.fail("run.controller", f"must be one of {', '.join(registry.NAMES)}, got {controller!r}")
        try:
            gains = gains_mod.from_mapping(ctrl)
        except gains_mod.GainsError as exc:
            self.fail("controller", str(exc))
        return Scenario(name=str(name), source=self.source, description=str(run.get("description", "")),
                        duration=duration, dt=dt, seed=seed, x0=x0, trajectory=trajectory, lower=lower,
                        upper=upper, plant=plant, gains=gains, raw=self.raw, controller=controller)  # fmt: skip

    def check_bounds(self, key: str, low: Signal, up: Signal, duration: float):
        t = np.linspace(0.0, duration, max(2, int(duration * 20) + 1))
        gap = np.array([up(v) - low(v) for v in t])
        if np.any(gap <= 0):
            bad = t[np.argmax(gap <= 0)]
            self.fail(key, f"lower bound is not below the upper bound at t = {bad:.2f} s")
