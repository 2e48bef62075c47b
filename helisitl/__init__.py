"""heli-sitl: the pieces shared by simulator, autopilot and gcs.

jit (compilation switch), signals (sum-of-sinusoid signals, contract), kinematics
(rotation and Euler-rate matrices both cores use), wire_state (what MAVLink carries),
scenario (TOML scenarios), metrics (the metrics contract), inprocess (the closed loop in
one process), cli (the ``heli-sitl`` command); bus, dialect, recorder, bridge (the bus layer).
"""

__version__ = "0.1.0"
