"""The controller interface, version 1: how a law that heli-sitl does not ship flies in its loop.

This docstring is the contract. A change that breaks a controller written against it raises
:data:`API_VERSION`; a controller says which version it was written for (``api_version``) and one
written for another is refused by name when it is loaded.

What a controller gets, once per control frame (the control period ``dt`` is the scenario's
``[run] control_rate_hz``; the first frame of a run has ``initialise`` true):

- ``t`` (s, simulated) and ``dt`` (s);
- the measured state as the wire carries it (ODOMETRY, float32 then widened), :data:`MEAS_SIZE` floats:
  position NED (m, ``MEAS_POS``), velocity NED (m/s, ``MEAS_VEL``), attitude roll, pitch, yaw (rad,
  ``MEAS_ATT``), body rates p, q, r (rad/s, ``MEAS_RATES``);
- the references of that instant, :data:`REFS_SIZE` floats: the desired position (``REFS_POS_D``) and yaw
  (``REFS_PSI_D``), the six lower and upper bounds X, Y, Z, phi, theta, psi (``REFS_LOW``, ``REFS_UP``:
  the time-varying boundaries the ground station sets), and the safe position reference after the
  paper's SPA (``REFS_POS_SAFE``: the desired position pulled inside the bounds with the scenario's
  margin, as the shipped scheme's front end computes it; the SPA has no derivative, so none is given);
- the vehicle it flies as the controller's model knows it (:class:`Vehicle`);
- its parameters, by name, each inside its declared :class:`Parameter` range.

What it returns: the main-rotor thrust (N, upward positive) and the three body torques (N m) that
HIL_ACTUATOR_CONTROLS carries. The autopilot limits them to the actuators' range and puts them through
the wire's float32 normalisation, as it does the shipped controllers' output.

It may publish named internal signals (``signals``: their names, at most :data:`MAX_SIGNALS` of at most
:data:`MAX_SIGNAL_NAME` ASCII characters, no comma); their values of each frame reach the run's log: one
HELI_CTRL_USER per control frame (all the values, and the names, comma-separated), from heli-autopilot as
from the in-process run's log writer (whose RunLog keeps them in ``signals``); ``heli-log plot --signals``
plots them.

It owns its state: ``reset`` starts each run (and a restart after a fault); nothing else is kept
between runs, so the same seed gives the same run. It must not keep references to the arrays it is given
(they are reused) nor write into them.

Two forms, one contract:

**Plain Python** (:class:`Controller`): subclass it, declare ``parameters`` and ``signals``, implement
``step(frame) -> (thrust, tx, ty, tz)``; :class:`Frame` holds the values above as numpy arrays. Called
once per control frame; the simplest to write and debug.

**Compiled** (:class:`CompiledController`): a numba-compiled function (nopython) over arrays,
``step(t, dt, meas, refs, vehicle, params, state, initialise, cmd, signals)``: ``vehicle`` the
:data:`VEHICLE_SIZE` floats of :meth:`Vehicle.as_array`, ``params`` the parameters in declared order,
``state`` ``state_size`` floats it owns (zero at the start of a run), ``cmd`` (4) and ``signals`` are
written. It runs inside the compiled in-process loop and Monte Carlo at the speed of the shipped ones.

What happens when a controller misbehaves (raises, returns a non-finite or huge value, the wrong shape,
writes into its inputs): the autopilot holds the last command, says the controller's name and the fault
in a STATUSTEXT, counts it, and restarts the controller at the next frame; the autopilot itself goes on.
In heli-autopilot a step that overruns its period (or ``heli-autopilot --controller-budget MS``) by its own
doing (more CPU time than that, or a wait of its own: a sleep, I/O; not a preemption by a loaded host) holds the
last command for its frame, said (once a second) and counted; the controller is not restarted, and in lockstep
simulated time waits for the late step (the run slows, reported as its real-time factor). In process an overrun
is counted and its command used (a run there is the same whatever the machine's load).

**Shipped** (:class:`ShippedController`): heli-sitl's own (``proposed``, ``pid``, ...) are declared with this
interface too (``autopilot.laws.shipped``) and registered, listed and given their parameters by the same path
as a user's; each is the shipped compiled step with its gain selectors, flown inside the compiled loop.

Registering: an installed package names its controllers in the entry-point group
:data:`ENTRY_POINT_GROUP` (``name = "package.module:attribute"``); anywhere a controller name is
accepted, ``package.module:attribute`` works too. ``heli-sitl controllers`` lists what is installed.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

API_VERSION = 1
ENTRY_POINT_GROUP = "heli_sitl.controllers"
MAX_SIGNALS = 16  # HELI_CTRL_USER.value
MAX_SIGNAL_NAME = 10  # 16 names of 10 and their commas fill HELI_CTRL_USER.names

MEAS_POS, MEAS_VEL, MEAS_ATT, MEAS_RATES = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12)
MEAS_SIZE = 12
REFS_POS_D, REFS_PSI_D, REFS_LOW, REFS_UP, REFS_POS_SAFE = 0, 3, 4, 10, 16
REFS_SIZE = 19
VEHICLE_FIELDS = ("mass", "jx", "jy", "jz", "g", "thrust_max", "torque_max")
VEHICLE_SIZE = len(VEHICLE_FIELDS)


class ControllerError(ValueError):
    """A controller that does not keep this contract (said when it is loaded or configured)."""


@dataclass(frozen=True)
class Parameter:
    """A tunable value: its default and the closed range [low, high] it is accepted in."""

    default: float
    low: float = -math.inf
    high: float = math.inf
    doc: str = ""

    def check(self, name: str, value) -> float:
        """``value`` as a float if it is a number inside the range; ControllerError saying why not."""
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise ControllerError(f"{name} must be a finite number, got {value!r}")
        if not self.low <= value <= self.high:
            raise ControllerError(f"{name} = {value:g} outside its range [{self.low:g}, {self.high:g}]")
        return float(value)


@dataclass(frozen=True)
class Vehicle:
    """The vehicle as the controller's model knows it (the scenario's nominal values and limits)."""

    mass: float  # kg
    jx: float  # kg m^2
    jy: float
    jz: float
    g: float  # m/s^2, NED: gravity points along +z
    thrust_max: float  # N
    torque_max: float  # N m

    def as_array(self) -> np.ndarray:
        return np.array([getattr(self, f) for f in VEHICLE_FIELDS], dtype=np.float64)


class Frame:
    """One control frame's inputs for a plain controller (read-only views; copy what you keep)."""

    __slots__ = ("t", "dt", "initialise", "position", "velocity", "attitude", "rates", "pos_desired",
                 "psi_desired", "lower", "upper", "pos_safe", "meas", "refs")  # fmt: skip

    def __init__(self, t: float, dt: float, meas: np.ndarray, refs: np.ndarray, initialise: bool):
        self.t, self.dt, self.initialise, self.meas, self.refs = t, dt, initialise, meas, refs
        self.position, self.velocity = meas[MEAS_POS], meas[MEAS_VEL]
        self.attitude, self.rates = meas[MEAS_ATT], meas[MEAS_RATES]
        self.pos_desired, self.psi_desired = refs[REFS_POS_D : REFS_POS_D + 3], float(refs[REFS_PSI_D])
        self.lower, self.upper = refs[REFS_LOW : REFS_LOW + 6], refs[REFS_UP : REFS_UP + 6]
        self.pos_safe = refs[REFS_POS_SAFE : REFS_POS_SAFE + 3]


class Controller:
    """The plain-Python form. ``__init__(params, vehicle)`` gets the checked parameters (a dict by name)
    and the :class:`Vehicle`; ``reset()`` is called before the first frame of every run."""

    api_version = API_VERSION
    label: str | None = None  # the row name in reports (default: the registered name)
    parameters: Mapping[str, Parameter] = {}
    signals: Sequence[str] = ()

    def __init__(self, params: Mapping[str, float], vehicle: Vehicle):
        self.params, self.vehicle = dict(params), vehicle
        self.published = dict.fromkeys(self.signals, 0.0)

    def publish(self, name: str, value: float) -> None:
        """Set one declared signal's value for this frame's log."""
        if name not in self.published:
            raise ControllerError(f"signal {name!r} is not declared in {type(self).__name__}.signals")
        self.published[name] = float(value)

    def reset(self) -> None:
        """Forget every state: a new run (or a restart after a fault) begins at the next frame."""

    def step(self, frame: Frame):
        """(thrust N, torque x, y, z N m) for ``frame``."""
        raise NotImplementedError


@dataclass(frozen=True)
class CompiledController:
    """The compiled form: ``step`` a numba-compiled function of the signature in this module's docstring."""

    step: object
    parameters: Mapping[str, Parameter]
    state_size: int = 0
    signals: Sequence[str] = ()
    label: str | None = None
    api_version: int = API_VERSION

    def param_array(self, params: Mapping[str, float]) -> np.ndarray:
        return np.array([params[name] for name in self.parameters], dtype=np.float64)


@dataclass(frozen=True)
class ShippedController:
    """A controller heli-sitl ships: the compiled step of ``autopilot.laws.controller`` with the gain
    ``selectors`` that choose its law and observer; its ``parameters`` are the gains (PARAM_SET names)."""

    selectors: Mapping[str, object]
    parameters: Mapping[str, Parameter]
    label: str
    signals: Sequence[str] = ()
    api_version: int = API_VERSION


def check_parameters(declared: Mapping[str, Parameter], given: Mapping[str, object], who: str) -> dict[str, float]:
    """The declared parameters' values: defaults, then ``given`` (unknown names and values outside their
    range refused with ControllerError naming ``who`` and the reason)."""
    unknown = sorted(set(given) - set(declared))
    if unknown:
        raise ControllerError(f"{who}: unknown parameter {unknown[0]!r} (declared: {', '.join(declared) or 'none'})")
    values = {name: p.check(name, p.default) for name, p in declared.items()}
    for name, value in given.items():
        try:
            values[name] = declared[name].check(name, value)
        except ControllerError as exc:
            raise ControllerError(f"{who}: {exc}") from None
    return values
