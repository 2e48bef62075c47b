"""``autopilot.commands``, the path users import: :mod:`autopilot.services.commands` itself."""

import sys

from .services import commands

sys.modules[__name__] = commands
