"""``autopilot.fixed_time``, the path users import: :mod:`autopilot.paper.fixed_time` itself."""

import sys

from .paper import fixed_time

sys.modules[__name__] = fixed_time
