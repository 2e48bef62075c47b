"""The shipped controllers declared with the controller interface (:class:`autopilot.api.ShippedController`),
by name: what :func:`autopilot.plugins.resolve` registers for ``proposed``, ``pid``, ... through the path it takes
for a user's controller. Each is the compiled step of :mod:`.controller` with the selectors of :mod:`.registry`;
its parameters are the gains PARAM_SET may set, each with its range (:mod:`.gain_parameters`)."""

from __future__ import annotations

import math

from .. import api
from . import registry


def gain_parameters() -> dict[str, api.Parameter]:
    """The settable gains as parameters: by field name, the default, [0, ceiling], the PARAM_SET name."""
    from .gain_parameters import CEILED, GAIN_MAX, NAMES, SETTABLE
    from .gains import FIELDS

    out = {}
    for pname in sorted(SETTABLE):
        fname = NAMES[pname]
        default = FIELDS[fname]
        high = 1.0 if isinstance(default, bool) else GAIN_MAX if fname in CEILED else math.inf
        out[fname] = api.Parameter(float(default), 0.0, high, "PARAM_SET " + pname)
    return out


SHIPPED = {name: api.ShippedController(registry.selectors(name), gain_parameters(), registry.LABELS[name])
           for name in registry.NAMES}  # fmt: skip
