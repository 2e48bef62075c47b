"""Alias: ``autopilot.registry`` is :mod:`autopilot.laws.registry`, where the module lives now.

Kept so that user code importing the flat path keeps working: the two names are the same module object.
The product imports the new path."""

import sys

from .laws import registry

sys.modules[__name__] = registry
