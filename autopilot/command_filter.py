"""Alias: ``autopilot.command_filter`` is :mod:`autopilot.paper.command_filter`, where the module lives now.

Kept so that user code importing the flat path keeps working: the two names are the same module object.
The product imports the new path."""

import sys

from .paper import command_filter

sys.modules[__name__] = command_filter
