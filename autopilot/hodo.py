"""``autopilot.hodo``, the path users import: :mod:`autopilot.paper.hodo` itself."""

import sys

from .paper import hodo

sys.modules[__name__] = hodo
