"""Alias: ``autopilot.references`` is :mod:`autopilot.services.reference_table`, where the module lives now.

Kept so that user code importing the flat path keeps working: the two names are the same module object.
The product imports the new path."""

import sys

from .services import reference_table

sys.modules[__name__] = reference_table
