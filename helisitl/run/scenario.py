"""A scenario ready to fly: the parsed file plus the parameters of both cores.

:mod:`helisitl.core.scenario` parses the file into plain data; here the plant's parameters
(``simulator.params.from_scenario``) and the controller's gains (``autopilot.laws.gains.from_scenario``)
are built from it, for the orchestration (the in-process loop, the launcher, benchmarks and tests).
The process shells build only their own half.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from autopilot.laws import gains as gains_mod
from autopilot.laws import registry
from autopilot.services import reference_table as refs_mod
from helisitl.core.scenario import (  # noqa: F401 - re-exported for the orchestration
    ANGLE_AXES,
    AXES,
    POSITION_AXES,
    SHIPPED,
    ScenarioData,
    ScenarioError,
    check_duration,
    control_steps,
    parse_file,
    resolve,
)
from helisitl.core.scenario import from_dict as parse_dict
from simulator import params as plant_params
from simulator.params import PlantParams


@dataclass
class Scenario(ScenarioData):
    plant: PlantParams = None
    gains: gains_mod.Gains = None
    controller_overrides: dict = None  # --set values of a user's controller's parameters (autopilot.plugins)

    def reference_table(self) -> np.ndarray:
        """The (REF_SIZE, SIGNAL_WIDTH) table the compiled loop evaluates into ``refs``."""
        return refs_mod.reference_table(self)

    def with_gains(self, **overrides) -> Scenario:
        """A copy with some controller parameters changed (ablations, sweeps)."""
        merged = gains_mod.as_mapping(self.gains)
        merged.update(overrides)
        copy = Scenario(**{f: getattr(self, f) for f in self.__dataclass_fields__})
        copy.gains = gains_mod.from_mapping(merged)
        return check_rate(copy)

    def with_control_rate(self, rate_hz: float) -> Scenario:
        """A copy whose controller runs at ``rate_hz`` (a whole divisor of the plant rate)."""
        copy = Scenario(**{f: getattr(self, f) for f in self.__dataclass_fields__})
        copy.control_every = control_steps(rate_hz, self.dt, "control_rate_hz")
        return check_rate(copy)

    def with_controller(self, name: str) -> Scenario:
        """A copy flying the controller ``name`` (proposed, ndo, pid, ..., or a user's: autopilot.plugins)."""
        from autopilot import api, plugins

        try:
            reg = plugins.resolve(name)
            if not reg.built_in:
                plugins.parameters_of(reg, self.controller.get(name))
            copy = self.with_gains(**registry.selectors(name if reg.built_in else registry.DEFAULT))
        except (registry.UnknownController, api.ControllerError) as exc:
            raise ScenarioError(str(exc)) from None
        copy.controller_name = name
        return copy


def check_rate(sc: Scenario) -> Scenario:
    """``sc`` if its filters stay stable at its controller rate (Euler at the frame period), else
    ScenarioError: the same refusal for the in-process loop and the processes."""
    problems = gains_mod.discretisation_problems(sc.gains, sc.control_dt_us * 1e-6)
    if problems:
        raise ScenarioError(f"{sc.source}: run.control_rate_hz: controller at {sc.control_rate_hz:g} Hz: "
                            + "; ".join(problems))  # fmt: skip
    return sc


def assemble(data: ScenarioData) -> Scenario:
    """Both cores' parameters for parsed ``data``; a bad [controller] raises ScenarioError."""
    fields = {f: getattr(data, f) for f in ScenarioData.__dataclass_fields__}
    # gains.from_scenario refuses a controller rate at which a filter would diverge (check_rate's test)
    from autopilot import plugins

    plugins.check_scenario(data)  # a user's controller named in [run] controller: it loads, its table fits
    return Scenario(**fields, plant=plant_params.from_scenario(data), gains=gains_mod.from_scenario(data))


def load(name_or_path: str) -> Scenario:
    return assemble(parse_file(name_or_path))


def from_dict(raw: dict, source: str = "<scenario>") -> Scenario:
    return assemble(parse_dict(raw, source))
