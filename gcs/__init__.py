"""The ground-station side: talk to an autopilot over the bus (``link``)."""
