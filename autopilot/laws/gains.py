"""Design parameters of the controller (Section 5, with the ERRATA corrections).

A namedtuple so the compiled step can read it by name. Scalars stand for h * I (the paper's
gains are all multiples of the identity). ``from_mapping`` builds it from the scenario's
``[controller]`` table and rejects unknown keys and invalid values with a clear message.
"""

import math
from collections import namedtuple

import numpy as np

from ..paper.fls import N_RULES
from ..paper.hodo import MAX_ORDER, is_hurwitz
from . import ftdo, ndo, pid, registry

FIELDS = {
    # plant model the controller assumes (nominal, E22)
    "mass": 800.0, "jx": 358.4, "jy": 777.9, "jz": 601.4, "g": 9.8,
    # fixed-time exponents (E1): 4j-3 = 0.2, 4l-3 = 1.4
    "j_exp": 0.8, "l_exp": 1.1,
    # backstepping gains: tuned with bench/tune.py (README, 'Gains' and R1-R5)
    "h11": 0.5, "h12": 1.78, "h21": 0.078, "h22": 2.03,
    "h31": 0.07, "h32": 11.1, "h41": 0.01, "h42": 15.9,
    # second-order DSC (14), E5/E20/E26
    "dsc_pos_sigma1": 1.0, "dsc_pos_sigma2": 0.1, "dsc_att_sigma1": 68.6, "dsc_att_sigma2": 95.6,
    # command filters (26)-(29), E18/E26
    "gamma1": 80.0, "gamma2": 20.3, "gamma3": 64.8, "gamma4": 123.0,
    "nu1": 0.5, "nu2": 1.0, "nu3": 1.0, "nu4": 0.45,
    # compensation (34)
    "k_rho1": 2.76, "k_rho2": 2.0, "k_rho3": 2.0, "k_rho4": 2.0,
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
    # departures R1-R5 (README, 'The paper, as implemented'); 0 = the paper's law
    # R1 boundary layers of sig^(4j-3) (m, m/s, rad, rad/s)
    "sig_layer1": 0.18, "sig_layer2": 0.19, "sig_layer3": 0.0, "sig_layer4": 0.0,
    "hodo_filter1": 2.9, "hodo_filter2": 0.0,  # R2 low-pass of D_hat in the laws, rad/s
    "hodo_filter_ff": 0.0,  # R2: weight of the D_hat' feed-forward in that filter (0: plain low-pass)
    "cf3_rate_max": 0.0, "cf4_rate_max": 19.5,  # R3 rate limits of the filters (28) rad/s, (29) rad/s^2
    "spa_min_att_deg": 1.6,  # R4 absolute floor of the SPA angle margin, deg
    "force_filter": 0.0,  # R5 low-pass of the horizontal Sigma_1 before the extraction (60), rad/s
    "e2_filter": 0.0,  # R5 low-pass of the horizontal e2 in Sigma_1 (57), rad/s
    # ablations; use_spa switches the position SPA (the safety boundaries of P), use_spa_attitude
    # the angle clamp (without it the start-up pitch demand tumbles the vehicle within 0.5 s)
    "use_fls": True, "use_hodo": True, "use_spa": True, "use_spa_attitude": True,
    # the law and observer kinds (autopilot.registry: selected by a controller name)
    "law": registry.LAW_BACKSTEPPING, "observer": registry.OBSERVER_HODO,
    **ndo.FIELDS, **ftdo.FIELDS, **pid.FIELDS,  # the gains of the other controllers, in their modules
}  # fmt: skip
ARRAY_FIELDS = ("hodo_k1", "hodo_k2", "fls_centres1", "fls_centres2", "gv", "gmu", "hodo_bw1", "hodo_bw2")
ARRAY_DEFAULTS = {
    "hodo_k1": [2.0, 2.0],
    "hodo_k2": [1.5, 4.0],
    "hodo_bw1": [1.0, 1.0, 1.0],  # per-axis (X, Y, Z) bandwidth factor of HODO-1 (hodo.gain)
    "hodo_bw2": [1.0, 1.0, 1.0],  # of HODO-2 (roll, pitch, yaw)
    "fls_centres1": [12.0 - 2.0 * i for i in range(1, N_RULES + 1)],
    "fls_centres2": [(12.0 - 2.0 * i) / 10.0 for i in range(1, N_RULES + 1)],
    "gv": [0.03, 0.1, 0.3, 0.006, 0.6],
    "gmu": [0.01, 0.02, 0.1],
}

ZERO_ALLOWED = ("sig_layer1", "sig_layer2", "sig_layer3", "sig_layer4", "hodo_filter1", "hodo_filter2",
                "cf3_rate_max", "cf4_rate_max", "spa_min_att_deg", "hodo_filter_ff", "force_filter",
                "e2_filter")  # fmt: skip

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
        if key in ZERO_ALLOWED:
            if out[key] < 0:
                raise GainsError(f"{key} must be zero (off) or positive, got {value!r}")
        elif key not in ("ito_coef",) and out[key] <= 0:
            raise GainsError(f"{key} must be positive, got {value!r}")
    if not 0.75 < out["j_exp"] < 1.0:
        raise GainsError(f"j_exp must lie in (0.75, 1) (E1 amended), got {out['j_exp']}")
    if out["l_exp"] <= 1.0:
        raise GainsError(f"l_exp must exceed 1, got {out['l_exp']}")
    for key in ("spa_h_pos", "spa_h_att"):
        if not 0.0 < out[key] < 0.5:
            raise GainsError(f"{key} must lie in (0, 0.5) (Sec. 3.1), got {out[key]}")
    if out["law"] not in registry.LAWS or out["observer"] not in registry.OBSERVERS:
        raise GainsError(f"law must be one of {registry.LAWS} and observer one of {registry.OBSERVERS}")
    if not 0.5 < out["ftdo_a"] < 1.0 < out["ftdo_b"]:
        raise GainsError(f"ftdo_a must lie in (0.5, 1) and ftdo_b exceed 1, got {out['ftdo_a']}, {out['ftdo_b']}")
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
    for key in ("hodo_bw1", "hodo_bw2"):
        if len(out[key]) != 3 or np.any(out[key] <= 0):
            raise GainsError(f"{key} must be 3 positive per-axis factors, got {list(out[key])}")
    if len(out["gv"]) != 5 or len(out["gmu"]) != 3:
        raise GainsError("gv needs 5 coefficients and gmu 3")
    for inner, outer in ((2, 1), (4, 3)):
        # E18: with e = 0 the compensated loop is s^3 + 2 nu G s^2 + G^2 s + k_rho G^2 (G = gamma of
        # the inner filter, k_rho of the outer compensator); Routh: stable iff G > k_rho / (2 nu).
        g, nu, k = out[f"gamma{inner}"], out[f"nu{inner}"], out[f"k_rho{outer}"]
        if g <= k / (2.0 * nu):
            raise GainsError(f"gamma{inner} = {g} must exceed k_rho{outer}/(2 nu{inner}) = {k / (2 * nu)} (E18)")
    return Gains(**out)


def as_mapping(g: Gains) -> dict:
    """The values of ``g`` as :func:`from_mapping` takes them (observer gains without their padding)."""
    merged = {k: getattr(g, k) for k in g._fields}
    for key in ("hodo_k1", "hodo_k2"):
        merged[key] = list(merged[key][: merged["hodo_order"]])
    return merged


def check(g: Gains, dt: float | None = None) -> Gains:
    """``g`` if the scenario loader would accept it: every check of :func:`from_mapping` (E18, ranges,
    Hurwitz observers) and, for a controller period ``dt``, :func:`discretisation_problems`;
    GainsError naming the problem otherwise (PARAM_SET changes gains in flight through this)."""
    _validate(as_mapping(g))
    problems = discretisation_problems(g, dt) if dt is not None else []
    if problems:
        raise GainsError("; ".join(problems))
    return g


# first-order low-passes x += w (u - x) dt (R2, R5, the PID's derivative): Euler is stable iff w dt < 2
LOWPASS_FIELDS = ("hodo_filter1", "hodo_filter2", "force_filter", "e2_filter", "pid_d_filter")


def discretisation_problems(g: Gains, dt: float) -> list[str]:
    """Why an explicit Euler step of ``dt`` (the controller's period) would make a filter of ``g`` diverge.

    A command filter's poles are Gamma(-nu +- j sqrt(1 - nu^2)) (nu < 1) or real; Euler keeps
    |1 + lambda dt| < 1 iff Gamma dt < 2 nu for nu <= 1. A DSC's poles are the roots of
    s^2 + sigma1 s + sigma2; a first-order low-pass of bandwidth w has the pole -w. A run at a low
    controller rate (``--rate``) must pass this check."""
    problems = []
    for name in LOWPASS_FIELDS:
        w = getattr(g, name)
        if w * dt >= 2.0:
            problems.append(f"{name} = {w:g} rad/s diverges at dt = {dt:g} s (Euler needs w dt < 2)")
    for i in (1, 2, 3, 4):
        gamma, nu = getattr(g, f"gamma{i}"), getattr(g, f"nu{i}")
        poles = np.roots([1.0, 2.0 * nu * gamma, gamma * gamma])
        if np.any(np.abs(1.0 + poles * dt) >= 1.0):
            problems.append(f"command filter {i}: gamma{i} = {gamma:g}, nu{i} = {nu:g} diverge at dt = {dt:g} s"
                            f" (Euler needs gamma dt < 2 nu)")  # fmt: skip
    for name in ("k_rho2", "k_rho4"):  # (34): d rho/dt = -k_rho rho, Euler like a low-pass
        k = getattr(g, name)
        if k * dt >= 2.0:
            problems.append(f"{name} = {k:g} 1/s diverges at dt = {dt:g} s (Euler needs k_rho dt < 2)")
    for name in ("pos", "att"):
        s1, s2 = getattr(g, f"dsc_{name}_sigma1"), getattr(g, f"dsc_{name}_sigma2")
        if np.any(np.abs(1.0 + np.roots([1.0, s1, s2]) * dt) >= 1.0):
            problems.append(f"DSC {name}: sigma = ({s1:g}, {s2:g}) diverge at dt = {dt:g} s")
    return problems


def from_scenario(data, controller: str | None = None) -> Gains:
    """The gains of a parsed scenario (:class:`helisitl.core.scenario.ScenarioData`): its [controller]
    table, with the plant model and limits taken from [vehicle], [disturbance] and [actuators], and
    the selectors of the controller named by ``controller`` (``--controller``) or else by the
    scenario's ``[run] controller`` (autopilot.registry; for any other name, a user's controller that
    :func:`autopilot.plugins.check_scenario` checks, the proposed scheme's gains, whose limits, full scales and
    SPA margin it shares); ScenarioError if a
    filter would diverge at the scenario's controller rate ([run] control_rate_hz)."""
    from helisitl.core.scenario import ScenarioError

    allowed = set(FIELDS) | set(ARRAY_FIELDS)
    # a [controller.NAME] sub-table holds a user's controller's parameters (autopilot.plugins), not gains
    table = {k: v for k, v in data.controller.items() if not isinstance(v, dict)}
    unknown = set(table) - allowed
    if unknown:
        raise ScenarioError(f"{data.source}: controller.{sorted(unknown)[0]}: unknown key "
                            f"(allowed: {', '.join(sorted(allowed))})")  # fmt: skip
    ctrl = table
    jx, jy, jz = data.inertia
    ctrl.update(mass=data.mass, jx=jx, jy=jy, jz=jz, g=data.g, gv=data.gv, gmu=data.gmu, **data.actuators)
    name = controller or data.controller_name
    if name not in registry.CONTROLLERS:  # a user's controller (checked by autopilot.plugins where it flies):
        name = registry.DEFAULT  # the gains give it the limits, full scales and SPA margin
    ctrl.update(registry.selectors(name))  # the name sets the law, observer and ablation switches
    try:
        gains = from_mapping(ctrl)
    except GainsError as exc:
        raise ScenarioError(f"{data.source}: controller: {exc}") from None
    period = data.control_dt_us * 1e-6  # the controller's step: refuse a rate at which a filter diverges
    problems = discretisation_problems(gains, period)
    if problems:
        raise ScenarioError(f"{data.source}: run.control_rate_hz: controller at {1.0 / period:g} Hz: "
                            + "; ".join(problems))  # fmt: skip
    return gains
