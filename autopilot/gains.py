"""Design parameters of the controller (Section 5, with the ERRATA corrections).

A namedtuple so the compiled step can read it by name. Scalars stand for h * I (the paper's
gains are all multiples of the identity). ``from_mapping`` builds it from the scenario's
``[controller]`` table and rejects unknown keys and invalid values with a clear message.
"""

import math
from collections import namedtuple

import numpy as np

from .fls import N_RULES
from .hodo import MAX_ORDER, is_hurwitz

FIELDS = {
    # plant model the controller assumes (nominal, E22)
    "mass": 800.0, "jx": 358.4, "jy": 777.9, "jz": 601.4, "g": 9.8,
    # fixed-time exponents (E1): 4j-3 = 0.2, 4l-3 = 1.4
    "j_exp": 0.8, "l_exp": 1.1,
    # backstepping gains: h1*, h2* retuned from E26 (README, 'Gains'); h3*, h4* as printed
    "h11": 0.4, "h12": 2.0, "h21": 0.2, "h22": 2.0,
    "h31": 0.1, "h32": 16.0, "h41": 0.01, "h42": 6.0,
    # second-order DSC (14), E5/E20/E26
    "dsc_pos_sigma1": 1.0, "dsc_pos_sigma2": 0.1, "dsc_att_sigma1": 50.0, "dsc_att_sigma2": 150.0,
    # command filters (26)-(29), E18/E26
    "gamma1": 80.0, "gamma2": 14.0, "gamma3": 40.0, "gamma4": 120.0,
    "nu1": 0.5, "nu2": 1.0, "nu3": 1.0, "nu4": 0.2,
    # compensation (34)
    "k_rho1": 2.5, "k_rho2": 2.0, "k_rho3": 2.0, "k_rho4": 2.0,
    # FLS (35)-(36), (56), (78), E19
    "lambda1": 3.0, "lambda2": 3.0, "fls_gamma1": 1.0, "fls_gamma2": 6.0, "fls_xi1": 1.0, "fls_xi2": 1.0,
    "fls_width1": 10.0, "fls_width2": 1.0,
    # HODO (47), (69): order and gains k_1..k_r per loop
    "hodo_order": 2,
    # SPA margins (E8)
    "spa_h_pos": 0.1, "spa_h_att": 0.05,
    # Ito correction coefficient (E13 amended) and the diffusion model the controller assumes
    "ito_coef": 0.75,
    # E14 guard on Sigma_13: at least kappa m g of upward force
    "vertical_floor": 0.1,
    # actuator limits and the full-scale values of the normalised HIL_ACTUATOR_CONTROLS
    "thrust_max": 40000.0, "torque_max": 20000.0, "thrust_fullscale": 40000.0, "torque_fullscale": 20000.0,
    # ablations; use_spa switches the position SPA (the safety boundaries of P), use_spa_attitude
    # the angle clamp (without it the start-up pitch demand tumbles the vehicle within 0.5 s)
    "use_fls": True, "use_hodo": True, "use_spa": True, "use_spa_attitude": True,
}  # fmt: skip
ARRAY_FIELDS = ("hodo_k1", "hodo_k2", "fls_centres1", "fls_centres2", "gv", "gmu")
ARRAY_DEFAULTS = {
    "hodo_k1": [2.0, 2.0],
    "hodo_k2": [1.5, 4.0],
    "fls_centres1": [12.0 - 2.0 * i for i in range(1, N_RULES + 1)],
    "fls_centres2": [(12.0 - 2.0 * i) / 10.0 for i in range(1, N_RULES + 1)],
    "gv": [0.03, 0.1, 0.3, 0.006, 0.6],
    "gmu": [0.01, 0.02, 0.1],
}

Gains = namedtuple("Gains", list(FIELDS) + list(ARRAY_FIELDS))


class GainsError(ValueError):
    """An invalid controller parameter; the message names it."""


def from_mapping(values: dict | None = None, **overrides) -> Gains:
    """Defaults, updated by ``values`` then ``overrides``; validated."""
    merged = dict(FIELDS)
    merged.update({k: list(v) for k, v in ARRAY_DEFAULTS.items()})
    for source in (values or {}, overrides):
        for key, value in source.items():
            if key not in merged:
                raise GainsError(f"unknown controller parameter {key!r}")
            merged[key] = value
    return _validate(merged)


def _validate(m: dict) -> Gains:
    out = {}
    for key, default in FIELDS.items():
        value = m[key]
        if isinstance(default, bool):
            if not isinstance(value, bool):
                raise GainsError(f"{key} must be true or false, got {value!r}")
            out[key] = value
            continue
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise GainsError(f"{key} must be a finite number, got {value!r}")
        out[key] = int(value) if isinstance(default, int) else float(value)
        if key not in ("ito_coef",) and out[key] <= 0:
            raise GainsError(f"{key} must be positive, got {value!r}")
    if not 0.75 < out["j_exp"] < 1.0:
        raise GainsError(f"j_exp must lie in (0.75, 1) (E1 amended), got {out['j_exp']}")
    if out["l_exp"] <= 1.0:
        raise GainsError(f"l_exp must exceed 1, got {out['l_exp']}")
    for key in ("spa_h_pos", "spa_h_att"):
        if not 0.0 < out[key] < 0.5:
            raise GainsError(f"{key} must lie in (0, 0.5) (Sec. 3.1), got {out[key]}")
    order = out["hodo_order"]
    if not 2 <= order <= MAX_ORDER:
        raise GainsError(f"hodo_order must be 2..{MAX_ORDER}, got {order}")
    for key in ARRAY_FIELDS:
        try:
            arr = np.asarray(m[key], dtype=float)
        except (TypeError, ValueError):
            raise GainsError(f"{key} must be a list of numbers, got {m[key]!r}") from None
        if arr.ndim != 1 or not np.all(np.isfinite(arr)):
            raise GainsError(f"{key} must be a list of finite numbers, got {m[key]!r}")
        out[key] = arr
    for key in ("hodo_k1", "hodo_k2"):
        if len(out[key]) != order:
            raise GainsError(f"{key} must have hodo_order = {order} entries, got {len(out[key])}")
        if not is_hurwitz(out[key]):
            raise GainsError(f"{key} = {list(out[key])} does not give a Hurwitz observer (E10)")
        out[key] = np.concatenate((out[key], np.zeros(MAX_ORDER - order)))
    for key in ("fls_centres1", "fls_centres2"):
        if len(out[key]) != N_RULES:
            raise GainsError(f"{key} must have {N_RULES} entries")
    if len(out["gv"]) != 5 or len(out["gmu"]) != 3:
        raise GainsError("gv needs 5 coefficients and gmu 3")
    for inner, outer in ((2, 1), (4, 3)):
        # E18: with e = 0 the compensated loop is s^3 + 2 nu G s^2 + G^2 s + k_rho G^2 (G = gamma of
        # the inner filter, k_rho of the outer compensator); Routh: stable iff G > k_rho / (2 nu).
        g, nu, k = out[f"gamma{inner}"], out[f"nu{inner}"], out[f"k_rho{outer}"]
        if g <= k / (2.0 * nu):
            raise GainsError(f"gamma{inner} = {g} must exceed k_rho{outer}/(2 nu{inner}) = {k / (2 * nu)} (E18)")
    return Gains(**out)


def from_scenario(data) -> Gains:
    """The gains of a parsed scenario (:class:`helisitl.core.scenario.ScenarioData`): its [controller]
    table, with the plant model and limits taken from [vehicle], [disturbance] and [actuators]."""
    from helisitl.core.scenario import ScenarioError

    allowed = set(FIELDS) | set(ARRAY_FIELDS)
    unknown = set(data.controller) - allowed
    if unknown:
        raise ScenarioError(f"{data.source}: controller.{sorted(unknown)[0]}: unknown key "
                            f"(allowed: {', '.join(sorted(allowed))})")  # fmt: skip
    ctrl = dict(data.controller)
    jx, jy, jz = data.inertia
    ctrl.update(mass=data.mass, jx=jx, jy=jy, jz=jz, g=data.g, gv=data.gv, gmu=data.gmu, **data.actuators)
    try:
        return from_mapping(ctrl)
    except GainsError as exc:
        raise ScenarioError(f"{data.source}: controller: {exc}") from None
