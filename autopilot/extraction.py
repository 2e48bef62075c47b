"""``autopilot.extraction``, the path users import: :mod:`autopilot.paper.extraction` itself."""

import sys

from .paper import extraction

sys.modules[__name__] = extraction
