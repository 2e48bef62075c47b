"""``autopilot.controller``, the path users import: :mod:`autopilot.laws.controller` itself."""

import sys

from .laws import controller

sys.modules[__name__] = controller
