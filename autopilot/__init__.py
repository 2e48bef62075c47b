"""The autopilot: the controller of Ren et al. (Drones 2024, 8, 679), corrected per ERRATA.md, and the vehicle
around it.

Grouped by what a maintainer comes for, because they change for different reasons:

- :mod:`autopilot.paper`: one module per block of the paper, named after it, citing its equations and
  the ERRATA tags it follows. Changed only when the reading of the paper changes.
- :mod:`autopilot.laws`: everything else that computes the command: the other laws and observers (PID
  baseline, NDO, FTDO), the gains and their parameter names, the controller registry and ``controller``,
  which composes the blocks into one compiled step. Pure numerics, no MAVLink.
- :mod:`autopilot.services`: the vehicle's sans-IO side: the mode machine, the mission execution, the
  failsafes, the telemetry and the MAVLink services (commands, parameters, missions, reference updates,
  link timing), each a decoded message and the time in, effects out.
- :mod:`autopilot.api`: the public controller interface (a user's law, plain Python or compiled), and
  :mod:`autopilot.plugins`: every controller by one kind of name (shipped, installed entry point or
  ``module:attribute``) and the guarded law that flies it; :mod:`autopilot.user_parameters` puts a user's
  parameters beside the gains over MAVLink.
- :mod:`autopilot.process` (``heli-autopilot``) wires them to the bus; :mod:`autopilot.options` is its
  command line.

The modules users import by their flat names (``autopilot.controller``, ``autopilot.spa``,
``autopilot.gains``, ...) are the grouped modules themselves under those names: the same module objects.
"""
