"""The ground station: a scripting API (``Vehicle``), the ``heli-gcs`` CLI, mission files, and
``link`` (the launcher's minimal link over the bus)."""

from .items import MissionItem
from .link import GcsLink, Refused, TimedOut
from .vehicle import Vehicle

__all__ = ["GcsLink", "MissionItem", "Refused", "TimedOut", "Vehicle"]
