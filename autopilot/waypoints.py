"""``autopilot.waypoints``, the path users import: :mod:`autopilot.services.waypoints` itself."""

import sys

from .services import waypoints

sys.modules[__name__] = waypoints
