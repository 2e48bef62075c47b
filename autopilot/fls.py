"""``autopilot.fls``, the path users import: :mod:`autopilot.paper.fls` itself."""

import sys

from .paper import fls

sys.modules[__name__] = fls
