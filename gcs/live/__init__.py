"""``heli-gcs live``: the run in the Foxglove app while it flies, as one more ground-side reader of the bus.

:mod:`.process` drains the run's bus into the live view's feed and server
(:mod:`helisitl.transport.live`); :mod:`.steering` relays the viewer's services and parameters to the
vehicle through the scripting API (:class:`gcs.Vehicle`), only with ``--live-control``. Nothing here is
imported by ``import gcs`` (foxglove-sdk loads only for the live view).
"""
