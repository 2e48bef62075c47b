"""Alias: ``autopilot.mission`` is :mod:`autopilot.services.mission`, where the module lives now.

Kept so that user code importing the flat path keeps working: the two names are the same module object.
The product imports the new path."""

import sys

from .services import mission

sys.modules[__name__] = mission
