"""The shipped controllers, by name: the list the CLI (``--controller``), the autopilot process, the
scenario key ``[run] controller`` and the comparison commands share; :mod:`autopilot.plugins` resolves
every name through it first, then an installed controller or ``module:attribute``.

A name selects a law and an observer through integer kinds in the gains (the compiled step
branches on them) plus the paper's ablation switches:

    proposed  the paper's scheme (SPA, DSC, command filters, fixed-time backstepping, FLS, HODO)
    no_fls    without the FLS (Table 3, "without FLS")
    no_hodo   without a disturbance observer (Table 3, "without HODO")
    no_spa    without the position SPA (Fig. 17, "without SPA")
    ndo       the HODO replaced by a first-order NDO, the observer of [25]  (autopilot/ndo.py)
    ftdo      the HODO replaced by a fixed-time DO, the observer of [43]    (autopilot/ftdo.py)
    pid       cascaded PID, position -> velocity -> attitude -> rate        (autopilot/pid.py)

A name sets every one of these selector keys (so ``proposed`` after ``no_fls`` restores the FLS);
gains given with ``--set`` afterwards still apply.
"""

LAW_BACKSTEPPING, LAW_PID = 1, 2
OBSERVER_HODO, OBSERVER_NDO, OBSERVER_FTDO = 1, 2, 3
LAWS = (LAW_BACKSTEPPING, LAW_PID)
OBSERVERS = (OBSERVER_HODO, OBSERVER_NDO, OBSERVER_FTDO)

BASE = {"law": LAW_BACKSTEPPING, "observer": OBSERVER_HODO, "use_fls": True, "use_hodo": True, "use_spa": True}
CONTROLLERS = {
    "proposed": {},
    "no_fls": {"use_fls": False},
    "no_hodo": {"use_hodo": False},
    "no_spa": {"use_spa": False},
    "ndo": {"observer": OBSERVER_NDO},
    "ftdo": {"observer": OBSERVER_FTDO},
    "pid": {"law": LAW_PID},
}
NAMES = tuple(CONTROLLERS)
LABELS = {  # the row names of Table 3
    "proposed": "proposed", "no_fls": "without FLS", "no_hodo": "without HODO", "no_spa": "without SPA",
    "ndo": "NDO [25]", "ftdo": "FTDO [43]", "pid": "cascaded PID",
}  # fmt: skip
DEFAULT = "proposed"


class UnknownController(ValueError):
    """A controller name not in the registry."""


def selectors(name: str) -> dict:
    """The gain keys that ``name`` sets (all of BASE)."""
    if name not in CONTROLLERS:
        raise UnknownController(f"unknown controller {name!r} (choose from {', '.join(NAMES)})")
    return {**BASE, **CONTROLLERS[name]}


def name_of(gains) -> str:
    """The registered name whose selectors ``gains`` carry, or 'custom'."""
    for name in NAMES:
        if all(getattr(gains, k) == v for k, v in selectors(name).items()):
            return name
    return "custom"
