"""Pure math both cores share: no I/O, no pymavlink, zenoh or mcap.

jit (the compilation switch), kinematics (rotation and Euler-rate matrices), signals
(sum-of-sinusoid signals: parser and compiled evaluation), wire_state (the float32 rounding of
state and commands that the wire imposes), scenario (the scenario file parser, plain data).
"""
