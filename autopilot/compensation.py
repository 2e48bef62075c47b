"""``autopilot.compensation``, the path users import: :mod:`autopilot.paper.compensation` itself."""

import sys

from .paper import compensation

sys.modules[__name__] = compensation
