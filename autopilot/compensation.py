"""Alias: ``autopilot.compensation`` is :mod:`autopilot.paper.compensation`, where the module lives now.

Kept so that user code importing the flat path keeps working: the two names are the same module object.
The product imports the new path."""

import sys

from .paper import compensation

sys.modules[__name__] = compensation
