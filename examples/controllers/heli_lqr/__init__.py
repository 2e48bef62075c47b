"""An LQR on the hover linearisation, for heli-sitl (autopilot.api, version 1), in both forms.

``LQR`` is the plain-Python form and ``LQR_COMPILED`` the compiled one; both run :func:`law.step`,
so they fly the same run.
"""

from .law import LQR, LQR_COMPILED

__all__ = ["LQR", "LQR_COMPILED"]
