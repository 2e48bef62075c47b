"""Orchestration, the only layer that imports simulator, autopilot and gcs together: the ``heli-sitl``
CLI, the launcher (separate processes), the in-process loop, scenario assembly (both cores'
parameters from a parsed file), and the commands that compare controllers
(``heli-sitl compare``), tune the PID and fly many runs (``heli-sitl montecarlo``)."""
