"""``autopilot.arming``, the path users import: :mod:`autopilot.services.arming` itself."""

import sys

from .services import arming

sys.modules[__name__] = arming
