"""Alias: ``autopilot.params`` is :mod:`autopilot.laws.gain_parameters`, where the module lives now.

Kept so that user code importing the flat path keeps working: the two names are the same module object.
The product imports the new path."""

import sys

from .laws import gain_parameters

sys.modules[__name__] = gain_parameters
