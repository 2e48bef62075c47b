"""``autopilot.params``, the path users import: :mod:`autopilot.laws.gain_parameters` itself."""

import sys

from .laws import gain_parameters

sys.modules[__name__] = gain_parameters
