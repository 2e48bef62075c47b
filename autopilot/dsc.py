"""Alias: ``autopilot.dsc`` is :mod:`autopilot.paper.dsc`, where the module lives now.

Kept so that user code importing the flat path keeps working: the two names are the same module object.
The product imports the new path."""

import sys

from .paper import dsc

sys.modules[__name__] = dsc
