"""``autopilot.ftdo``, the path users import: :mod:`autopilot.laws.ftdo` itself."""

import sys

from .laws import ftdo

sys.modules[__name__] = ftdo
