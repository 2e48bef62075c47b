"""``autopilot.references``, the path users import: :mod:`autopilot.services.reference_table` itself."""

import sys

from .services import reference_table

sys.modules[__name__] = reference_table
