"""The controllers one can fly, built in or installed, by one kind of name, and the law that flies one.

A name is a shipped controller (:mod:`autopilot.laws.shipped`: ``proposed``, ``pid``, ..., each an
:class:`autopilot.api.ShippedController`), an entry point of the group ``heli_sitl.controllers`` of an installed
package, or ``package.module:attribute``. :func:`resolve` registers every kind by one path (:func:`_register`:
the interface's checks, the same :class:`Registration`: name, label, form, parameters); :func:`installed`
lists them all (``heli-sitl controllers``).

:func:`new_law` builds what the loop calls once per control frame, whatever the form:
``law.step(t, meas, refs, dt, initialise, gains)`` fills ``law.cmd`` (the command as the plant will apply
it) and ``law.out`` (the log's controller buffer) and returns None, or the fault of a user's controller
(:class:`PluginLaw`: it raised, returned something not finite, beyond float32 or of the wrong shape, or wrote
into its inputs), in which case ``cmd`` is not to be used; the caller holds its last command and restarts the
law (``initialise``) at the next frame. A fault never escapes as an exception.

A step whose wall time overran its budget (the control period, or ``budget_s``) by its own doing is counted
(``faults["overrun"]``) and said (``law.overrun``): it spent more than the budget on the CPU, or it waited (a
sleep, I/O: a voluntary context switch of its thread). A step that was merely preempted by the host (a loaded
machine: the wall time of a 20 us step once reached 4 ms in CI) is not late by its own doing, and holding its
command would make a lockstep run depend on the machine's load (tests/test_plugin_acceptance.py: the same
metrics in process and across processes). With ``hold_overruns`` (heli-autopilot) its late command is
not used: ``cmd`` stays the last one for that frame (the controller is not restarted: its output was good, only
late); in lockstep simulated time waits for the late step, so the run slows and never desynchronises. Without
it (the in-process loop, which has no real time to keep) its command is used, so that a run there is the same
whatever the machine's load.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import resource
import time
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from helisitl.core.jit import entry, njit

from . import api
from .laws import registry, shipped
from .laws.controller import REF_LOW, REF_SIZE, REF_UP, new_buffers, run_step
from .laws.gains import Gains
from .laws.plugin_step import API_REFS_SIZE, actuate, api_refs, fill_out, new_out, out_of_range

BUILT_IN, PLAIN, COMPILED = "built-in", "plain", "compiled"
SHIPPED_SOURCE = "autopilot.laws.shipped"


class UnknownController(registry.UnknownController):
    """A name that is neither shipped, nor installed, nor an importable ``module:attribute``."""


@dataclass(frozen=True)
class Registration:
    name: str
    label: str
    form: str  # BUILT_IN, PLAIN or COMPILED
    source: str  # where it was found
    parameters: Mapping[str, api.Parameter] = field(default_factory=dict)
    signals: tuple[str, ...] = ()
    target: object = None  # the api.Controller subclass or api.CompiledController (None: built in)

    @property
    def built_in(self) -> bool:
        return self.form == BUILT_IN


def _entry_points():
    return importlib.metadata.entry_points(group=api.ENTRY_POINT_GROUP)


def _load_target(name: str):
    """(object, source) of a ``module:attribute`` or entry-point name."""
    if ":" in name:
        module, _, attr = name.partition(":")
        source = name
        try:
            obj = importlib.import_module(module)
            for part in attr.split("."):
                obj = getattr(obj, part)
        except ImportError as exc:
            raise UnknownController(f"controller {name!r}: cannot import {module}: {exc}") from None
        except AttributeError:
            raise UnknownController(f"controller {name!r}: {module} has no attribute {attr!r}") from None
        return obj, source
    matches = [ep for ep in _entry_points() if ep.name == name]
    if not matches:
        raise UnknownController(f"unknown controller {name!r} (known: {', '.join(known_names())}, "
                                "or give package.module:attribute)")  # fmt: skip
    ep = matches[0]
    try:
        return ep.load(), f"{ep.value} (entry point of {ep.dist.name if ep.dist else '?'})"
    except Exception as exc:  # noqa: BLE001 - an installed package that fails to import is named, not fatal
        raise UnknownController(f"controller {name!r}: entry point {ep.value} fails to load: "
                                f"{type(exc).__name__}: {exc}") from None  # fmt: skip


def _register(name: str, obj, source: str) -> Registration:
    if isinstance(obj, api.ShippedController):
        form = BUILT_IN
    elif isinstance(obj, api.CompiledController):
        form = COMPILED
    elif isinstance(obj, type) and issubclass(obj, api.Controller):
        form = PLAIN
    else:
        raise api.ControllerError(f"controller {name!r} ({source}) is neither an autopilot.api.Controller "
                                  "subclass nor an autopilot.api.CompiledController")  # fmt: skip
    if form == BUILT_IN and source != SHIPPED_SOURCE:  # the selectors reach into the shipped step: ours only
        raise api.ControllerError(f"controller {name!r} ({source}): an autopilot.api.ShippedController is "
                                  "heli-sitl's own (autopilot.laws.shipped)")  # fmt: skip
    if obj.api_version != api.API_VERSION:
        raise api.ControllerError(f"controller {name!r} was written for interface version {obj.api_version}, "
                                  f"this autopilot has version {api.API_VERSION}")  # fmt: skip
    params = dict(obj.parameters)
    for pname, p in params.items():
        if not isinstance(p, api.Parameter):
            raise api.ControllerError(f"controller {name!r}: parameter {pname!r} is not an autopilot.api.Parameter")
        p.check(f"controller {name!r}: default of {pname}", p.default)
    signals = tuple(obj.signals)
    if len(signals) > api.MAX_SIGNALS:
        raise api.ControllerError(f"controller {name!r}: {len(signals)} signals, at most {api.MAX_SIGNALS}")
    for signal in signals:
        if (not isinstance(signal, str) or not 0 < len(signal) <= api.MAX_SIGNAL_NAME or not signal.isascii()
                or "," in signal):  # fmt: skip
            raise api.ControllerError(f"controller {name!r}: signal name {signal!r} is not 1..{api.MAX_SIGNAL_NAME} "
                                      "ASCII characters without a comma (HELI_CTRL_USER.names)")  # fmt: skip
    return Registration(name, obj.label or name, form, source, params, signals, obj)


def resolve(name: str) -> Registration:
    """The registration of ``name``; UnknownController or api.ControllerError saying why not."""
    if name in shipped.SHIPPED:
        return _register(name, shipped.SHIPPED[name], SHIPPED_SOURCE)
    obj, source = _load_target(name)
    return _register(name, obj, source)


def known_names() -> tuple[str, ...]:
    return (*registry.NAMES, *sorted({ep.name for ep in _entry_points()} - set(registry.NAMES)))


def installed() -> list[Registration | tuple[str, str]]:
    """Every controller that can be named: a Registration each, or (name, why it cannot be loaded)."""
    out = []
    for name in known_names():
        try:
            out.append(resolve(name))
        except (UnknownController, api.ControllerError) as exc:
            out.append((name, str(exc)))
    return out


def vehicle_of(gains) -> api.Vehicle:
    return api.Vehicle(*(float(getattr(gains, f)) for f in api.VEHICLE_FIELDS))


def parameters_of(reg: Registration, table: Mapping | None = None, overrides: Mapping | None = None) -> dict:
    """The parameter values of a user's controller: its defaults, a scenario's ``[controller.NAME]`` table,
    then ``overrides`` (``--set``); api.ControllerError naming one outside its range."""
    return api.check_parameters(reg.parameters, {**(table or {}), **(overrides or {})}, f"controller {reg.name}")


@njit
def builtin_step(meas, refs, gain_values, state, dt, initialise, cmd, out, work):
    """A shipped controller's step (:meth:`BuiltinLaw.step`) with its gains given as a plain tuple of their
    values and made a Gains here: numba checks and unboxes a plain tuple of the 99 values in ~4 us, the
    namedtuple in ~14 us (this machine), at every frame."""
    run_step(meas, refs, Gains(*gain_values), state, dt, initialise, cmd, out, work)


class BuiltinLaw:
    """A shipped controller: the compiled step of :mod:`autopilot.laws.controller` with the gains (handed to
    it as a plain tuple, made once per gains object: PARAM_SET gives a new one)."""

    overrun = None  # not timed: the shipped steps take microseconds

    def __init__(self, reg: Registration):
        self.reg = reg
        self.state, self.cmd, self.out, self.work = new_buffers()
        self.faults = Counter()
        self._gains, self._gain_values = None, ()  # the gains last flown and their values

    def step(self, t, meas, refs, dt, initialise, gains):
        if gains is not self._gains:  # (its compiled entry for these types: no typing of the 99 values a call)
            self._gains, self._gain_values = gains, tuple(gains)
            self._step = entry(builtin_step, np.asarray(meas, dtype=np.float64), np.asarray(refs, dtype=np.float64),
                               self._gain_values, self.state, float(dt), bool(initialise), self.cmd, self.out,
                               self.work)  # fmt: skip
        self._step(meas, refs, self._gain_values, self.state, dt, initialise, self.cmd, self.out, self.work)
        return None


def _thread_usage() -> tuple[float, int]:
    """This thread's CPU seconds and voluntary context switches so far."""
    ru = resource.getrusage(resource.RUSAGE_THREAD)
    return ru.ru_utime + ru.ru_stime, ru.ru_nvcsw


def _own_doing(before: tuple[float, int], after: tuple[float, int], budget: float) -> bool:
    """Whether a step that took longer than ``budget`` in wall time did so itself (module doc): more CPU time
    than the budget, or a wait of its own; not when the host only preempted it."""
    return after[0] - before[0] > budget or after[1] > before[1]


class PluginLaw:
    """A user's controller, guarded: whatever it does, :meth:`step` returns (a fault or None)."""

    def __init__(self, reg: Registration, params: Mapping[str, float], vehicle: api.Vehicle, *,
                 budget_s: float | None = None, hold_overruns: bool = False):  # fmt: skip
        self.reg, self.params, self.vehicle = reg, dict(params), vehicle
        self.budget_s, self.hold_overruns = budget_s, hold_overruns  # budget None: the frame's period
        self.cmd, self.out, self.controls = np.zeros(4), new_out(), np.zeros(4)
        self.raw = np.zeros(4)
        self.refs = np.zeros(API_REFS_SIZE)
        self.signal_values = np.zeros(len(reg.signals))
        self.faults = Counter()  # fault kind -> frames
        self.overrun = None  # the last step's overrun, said by the caller
        if reg.form == COMPILED:
            self.state = np.zeros(reg.target.state_size)
            self.param_array = reg.target.param_array(self.params)
            self.vehicle_array = vehicle.as_array()
            self.instance = None
        else:
            self.instance = reg.target(dict(self.params), vehicle)

    def set_parameter(self, name: str, value) -> None:
        """One parameter changed in flight; api.ControllerError (nothing changed) when it may not be."""
        values = parameters_of(self.reg, self.params, {name: value})
        self.params = values
        if self.instance is not None:
            self.instance.params[name] = values[name]
        else:
            self.param_array = self.reg.target.param_array(values)

    def _call(self, t, meas, dt, initialise):
        if self.instance is None:
            if initialise:
                self.state[:] = 0.0
            self.raw[:] = 0.0
            self.reg.target.step(t, dt, meas, self.refs, self.vehicle_array, self.param_array, self.state,
                                 initialise, self.raw, self.signal_values)  # fmt: skip
            return self.raw
        if initialise:
            self.instance.reset()
        result = self.instance.step(api.Frame(t, dt, meas, self.refs, initialise))
        for i, name in enumerate(self.reg.signals):
            self.signal_values[i] = self.instance.published.get(name, 0.0)
        return result

    def step(self, t, meas, refs, dt, initialise, gains):
        api_refs(refs, gains.spa_h_pos, self.refs)
        given_meas, given_refs = meas.copy(), self.refs.copy()
        began, usage = time.perf_counter(), _thread_usage()
        try:
            result = self._call(t, given_meas, dt, initialise)
        except Exception as exc:  # noqa: BLE001 - a user's controller may not take the autopilot down
            return self._fault("raised", f"raised {type(exc).__name__}: {exc}")
        took, usage_after = time.perf_counter() - began, _thread_usage()
        try:
            raw = np.asarray(result, dtype=np.float64)
        except (TypeError, ValueError):
            return self._fault("wrong shape", f"returned {type(result).__name__}, not 4 numbers")
        if raw.shape != (4,):
            return self._fault("wrong shape", f"returned shape {raw.shape}, not (4,)")
        if not (np.array_equal(given_meas, meas) and np.array_equal(given_refs, self.refs)):
            return self._fault("mutated inputs", "wrote into its inputs")
        if out_of_range(raw):
            return self._fault(
                "not finite", f"returned {', '.join(f'{v:g}' for v in raw)} (not finite or beyond float32)"
            )
        budget = dt if self.budget_s is None else self.budget_s
        self.overrun = None
        if took > budget and _own_doing(usage, usage_after, budget):
            self.faults["overrun"] += 1
            what = "period" if self.budget_s is None else "budget"
            held = ": last command held" if self.hold_overruns else ""
            self.overrun = f"overran its {what} ({took * 1e3:.1f} ms > {budget * 1e3:.1f} ms){held}"
        if not (self.overrun and self.hold_overruns):
            actuate(raw, gains.thrust_max, gains.torque_max, gains.thrust_fullscale, gains.torque_fullscale,
                    self.cmd, self.controls)  # fmt: skip
        fill_out(refs, self.refs, self.cmd, self.out)
        return None

    def warm_up(self, gains, dt: float) -> None:
        """Compile (or load from numba's cache) what :meth:`step` calls, on made-up inputs; the next
        ``initialise`` restarts the controller. heli-sitl does it before it starts heli-autopilot, whose
        own warm-up then loads the caches within its start-up time."""
        refs = np.zeros(REF_SIZE)
        refs[REF_LOW : REF_LOW + 6], refs[REF_UP : REF_UP + 6] = -1.0, 1.0
        self.step(0.0, np.zeros(12), refs, dt, True, gains)
        self.faults.clear()

    def _fault(self, kind: str, text: str) -> str:
        self.faults[kind] += 1
        return f"controller {self.reg.name}: {text}"


def new_law(name: str, params_table: Mapping | None = None, overrides: Mapping | None = None, gains=None, **guard):
    """The law that flies controller ``name``; ``gains`` give a user's controller its Vehicle, ``guard`` its
    overrun handling (:class:`PluginLaw`'s ``budget_s``, ``hold_overruns``)."""
    reg = resolve(name)
    if reg.built_in:
        return BuiltinLaw(reg)
    return PluginLaw(reg, parameters_of(reg, params_table, overrides), vehicle_of(gains), **guard)


def label_of(name: str) -> str:
    """The row name of controller ``name`` in reports (Table 3's for the shipped ones)."""
    return registry.LABELS.get(name) or resolve(name).label


def check_scenario(data, name: str | None = None) -> None:
    """ScenarioError unless the controller ``name`` (default: ``[run] controller``) of parsed scenario ``data``
    loads and its ``[controller.NAME]`` table fits its declared parameters."""
    from helisitl.core.scenario import ScenarioError

    name = name or data.controller_name
    if name in registry.CONTROLLERS:
        return
    try:
        parameters_of(resolve(name), data.controller.get(name))
    except (UnknownController, api.ControllerError) as exc:
        raise ScenarioError(f"{data.source}: run.controller: {exc}") from None
