"""The ground station: a scripting API (``Vehicle``, used by the launcher, the CLI, the examples and
the tests; ``Fleet``: the vehicles seen on a link and operations on several), the ``heli-gcs`` CLI and
mission files. It shares the wire with the vehicle (the protocol constants and codec of
:mod:`helisitl.protocol`), never the simulator's or the autopilot's code: ``import gcs`` loads neither core
and no numba."""

from .errors import Refused, TimedOut
from .fleet import Answer, Fleet
from .items import MissionItem
from .vehicle import Vehicle

__all__ = ["Answer", "Fleet", "MissionItem", "Refused", "TimedOut", "Vehicle"]
