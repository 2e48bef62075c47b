"""``autopilot.pid``, the path users import: :mod:`autopilot.laws.pid` itself."""

import sys

from .laws import pid

sys.modules[__name__] = pid
