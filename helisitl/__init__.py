"""heli-sitl: the pieces shared by simulator, autopilot and gcs, in layers that run one way.

core (pure math both cores share) -> protocol (MAVLink dialect, constants, codec) -> transport
(bus, bridge) -> logs (MCAP recording and analysis) -> run (orchestration: CLI, launcher,
in-process loop, scenario assembly, metrics). tests/test_layering.py checks the directions.
"""

__version__ = "0.1.0"
