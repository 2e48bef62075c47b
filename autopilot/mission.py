"""``autopilot.mission``, the path users import: :mod:`autopilot.services.mission` itself."""

import sys

from .services import mission

sys.modules[__name__] = mission
