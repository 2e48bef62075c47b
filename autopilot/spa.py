"""``autopilot.spa``, the path users import: :mod:`autopilot.paper.spa` itself."""

import sys

from .paper import spa

sys.modules[__name__] = spa
