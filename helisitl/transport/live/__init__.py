"""The live view's shared half: what a Foxglove WebSocket server serves of a run, for both of its users.

``heli-gcs live`` (a ground station reading the bus, :mod:`gcs.live`) and ``heli-log replay --live`` (a finished
log, :mod:`helisitl.logs.logreplay`) serve the same topics, so Foxglove's layouts work on both and on the files:

- :mod:`.topics`: the topic names and the well-known JSON schemas of the 3-D scene;
- :mod:`.feed`: bus samples into the log's JSON channels at simulated time, at a wall-clock display rate (sans-IO);
- :mod:`.scene`: the 3-D scene (pose, trail, bounds box, safe reference, waypoints) from those messages;
- :mod:`.server`: the foxglove-sdk shell that serves them (time, services, parameters, playback control).

It sits beside the UDP bridge: another way from the bus to standard tools. Only :mod:`.server` imports
foxglove-sdk, so the sans-IO parts are tested without it.
"""
