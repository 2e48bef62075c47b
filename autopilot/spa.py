"""Alias: ``autopilot.spa`` is :mod:`autopilot.paper.spa`, where the module lives now.

Kept so that user code importing the flat path keeps working: the two names are the same module object.
The product imports the new path."""

import sys

from .paper import spa

sys.modules[__name__] = spa
