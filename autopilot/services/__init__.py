"""The vehicle's sans-IO side: state machines and MAVLink services that take a decoded message (or an
event) and the time and return effects (:mod:`autopilot.services.events`), so each is tested without a bus.

``modes`` (arm, mode, hold, ground station lost), ``mission_execution`` (the mission being flown) and
``helm`` (what the commands act on); ``failsafes``, ``telemetry``, ``arming``; the services with ``handles``
and ``handle(msg, now_us)``: ``commands``, ``parameter_protocol``, ``reference_updates``, ``timesync``,
``failsafes.GroundStationWatch`` and ``mission_execution.MissionService`` over the mission protocol
(``mission``, with ``waypoints`` for the trajectory between items); ``reference_table``, the references in
force.
"""
