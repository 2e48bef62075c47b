"""``autopilot.ndo``, the path users import: :mod:`autopilot.laws.ndo` itself."""

import sys

from .laws import ndo

sys.modules[__name__] = ndo
