"""``autopilot.registry``, the path users import: :mod:`autopilot.laws.registry` itself."""

import sys

from .laws import registry

sys.modules[__name__] = registry
