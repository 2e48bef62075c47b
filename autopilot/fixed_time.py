"""Alias: ``autopilot.fixed_time`` is :mod:`autopilot.paper.fixed_time`, where the module lives now.

Kept so that user code importing the flat path keeps working: the two names are the same module object.
The product imports the new path."""

import sys

from .paper import fixed_time

sys.modules[__name__] = fixed_time
