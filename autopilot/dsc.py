"""``autopilot.dsc``, the path users import: :mod:`autopilot.paper.dsc` itself."""

import sys

from .paper import dsc

sys.modules[__name__] = dsc
