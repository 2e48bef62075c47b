"""heli-sitl: the pieces shared by simulator, autopilot and gcs, in layers that run one way.

core (pure math both cores share) -> protocol (MAVLink dialect, constants, codec) -> transport
(bus, bridge) -> analysis (the metrics contract) -> logs (MCAP recording and reading) -> run
(orchestration: CLI, launcher, in-process loop, scenario assembly). tests/test_layering.py ranks the
layers, places simulator, autopilot and gcs among them, and checks the directions and that no import
cycle exists.
"""

__version__ = "0.1.0"
