"""``autopilot.gains``, the path users import: :mod:`autopilot.laws.gains` itself."""

import sys

from .laws import gains

sys.modules[__name__] = gains
