"""``autopilot.command_filter``, the path users import: :mod:`autopilot.paper.command_filter` itself."""

import sys

from .paper import command_filter

sys.modules[__name__] = command_filter
