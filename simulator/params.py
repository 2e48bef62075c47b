"""Parameters of the true plant (what the simulator simulates, not what the controller assumes).

E22: the true mass and inertia are ``uncertainty`` (10 %) above the controller's nominal
values; the nominal ones are kept too, so the simulator can report the model-uncertainty
terms Delta f_V, Delta f_mu the observer has to estimate (HELI_SIM_TRUTH).
"""

from collections import namedtuple

import numpy as np

from helisitl.core.signals import SIGNAL_WIDTH

PlantParams = namedtuple(
    "PlantParams",
    [
        "mass",  # true mass, kg
        "jx", "jy", "jz",  # true principal inertia, kg m^2
        "mass_nominal", "jx_nominal", "jy_nominal", "jz_nominal",  # the controller's model
        "g",  # gravity, m/s^2 (NED: +z is down)
        "d1",  # (3, SIGNAL_WIDTH) external force disturbance, m/s^2
        "d2",  # (3, SIGNAL_WIDTH) external torque disturbance, rad/s^2 (E23: literal)
        "gv",  # G_V coefficients (a, b, c, e, f): [a*Y*psi, b*cos(c*psi), e*sin(f*Z)]
        "gmu",  # G_mu coefficients (a, b, c): [a*u*w, 0, b*sin(c*w)]
        "thrust_max",  # N; thrust is also >= 0
        "torque_max",  # N m, symmetric limit on each axis
    ],
)  # fmt: skip


def make_plant_params(*, mass, inertia, g, d1, d2, gv, gmu, thrust_max, torque_max, uncertainty=0.1):
    """Build PlantParams from nominal values: the true plant is ``(1 + uncertainty)`` heavier (E22)."""
    k = 1.0 + uncertainty
    d1, d2 = np.asarray(d1, float), np.asarray(d2, float)
    if d1.shape != (3, SIGNAL_WIDTH) or d2.shape != (3, SIGNAL_WIDTH):
        raise ValueError("d1 and d2 must be three signal rows each")
    return PlantParams(
        float(mass * k), *(float(j * k) for j in inertia),
        float(mass), *(float(j) for j in inertia),
        float(g), d1, d2, np.asarray(gv, float), np.asarray(gmu, float),
        float(thrust_max), float(torque_max),
    )  # fmt: skip


def from_scenario(data) -> PlantParams:
    """The true plant of a parsed scenario (:class:`helisitl.core.scenario.ScenarioData`)."""
    a = data.actuators
    return make_plant_params(mass=data.mass, inertia=data.inertia, g=data.g, d1=data.d1, d2=data.d2, gv=data.gv,
                             gmu=data.gmu, thrust_max=a["thrust_max"], torque_max=a["torque_max"],
                             uncertainty=data.uncertainty)  # fmt: skip
