"""Bumpless transfer between the sources of the desired point (sans-IO: the shell passes the time).

The desired X, Y, Z, psi the law flies come from one source at a time: the reference table (mode trajectory), the
held point (mode hold, taken again at every accepted hold request) or the mission's leg (mode mission). A switch
from one to another would step the desired point by whatever lay between the two sources at that moment (the
tracking error, a leg's progress), and the position loop answers a step with its whole authority: a ground station
switching between trajectory and hold fifteen times a second (a fuzzer at the bridge, tests/test_fuzz_bridge.py)
made the desired roll jump between 0 and 27 deg at every switch and swung the vehicle past its 20 deg roll bound.

So at a switch the desired point keeps its value: the new source's point plus an offset e0 (the last output minus
the new source, at the switch) that dies away as

    e(tau) = e0 (1 + tau/T) exp(-tau/T)

continuous, with zero rate at tau = 0 (the rate handed over is the new source's) and its largest acceleration |e0|
/ T^2 at the switch. T = max(T_MIN_S, sqrt(|e0| / a)) with the waypoint limits' acceleration for the position (|e0|
the norm of the 3-vector offset) and their yaw acceleration for psi: a small offset is gone in about 4 T_MIN_S, a
large one goes with an acceleration of at most ``a`` and a speed of at most sqrt(|e0| a) / e. A switch during a
transition starts from the blended output, so a storm of switches moves the desired point no faster than one switch
does. psi's offset is the plain difference of the two desired yaws, both inside the psi bounds: never wrapped, so
that the blend never crosses +-180 deg.

Hold is blended too, although its point is where the vehicle is: taken at once, it steps the position error to zero
and the velocity demand with it (a vehicle moving at 0.47 m/s when a hold came was braked with a desired roll of 19
deg, which rolled it to 11.7 deg); blended, the desired point goes from the one it was flying to back to the held
point within the acceleration limit. A mission (re)started in flight begins at the last desired point already
(:mod:`.mission_execution`); its offset is zero. The first step of a flight, and the first after the controller
stood idle, take the source as it is: there is no previous output to keep.
"""

from __future__ import annotations

import math

from .waypoints import Limits

LIMITS = Limits()  # the waypoints' accelerations: a transition is no harsher than a mission leg
T_MIN_S = 0.5  # s: the shortest transition (a 0.1 m offset: 0.4 m/s^2 at the switch)
SETTLED = 20.0  # transitions end after this many time constants: the offset left, 4e-8 of e0, is no step


def _time_constant(size: float, accel: float) -> float:
    return max(T_MIN_S, math.sqrt(size / accel)) if accel > 0.0 else T_MIN_S


def decay(tau: float, time_constant: float) -> float:
    """(1 + tau/T) exp(-tau/T): 1 with zero slope at tau = 0, falling to 0."""
    x = tau / time_constant
    return (1.0 + x) * math.exp(-x)


class Transition:
    """Keeps the desired point continuous across switches of its source (module doc)."""

    def __init__(self, limits: Limits = LIMITS):
        self.accel, self.yaw_accel = limits.accel, limits.yaw_accel
        self.reset()

    def reset(self) -> None:
        """The controller stood idle: the next step takes its source as it is."""
        self.source = None
        self.last: tuple[float, float, float, float] | None = None  # the last output X, Y, Z, psi
        self.offset = (0.0, 0.0, 0.0, 0.0)
        self.t0_us = 0
        self.t_pos = self.t_psi = T_MIN_S
        self.active = False

    def apply(self, t_us: int, source, r) -> None:
        """``r[0:4]`` (the desired X, Y, Z, psi of ``source`` at ``t_us``) made the blended desired point, in
        place. ``source`` names where ``r[0:4]`` came from (any value compared with ``==``: a change is a
        switch)."""
        if self.last is not None and source != self.source:
            e = tuple(self.last[i] - r[i] for i in range(4))
            if all(math.isfinite(v) for v in e):
                self.offset, self.t0_us, self.active = e, t_us, True
                self.t_pos = _time_constant(math.sqrt(e[0] ** 2 + e[1] ** 2 + e[2] ** 2), self.accel)
                self.t_psi = _time_constant(abs(e[3]), self.yaw_accel)
        self.source = source
        if self.active:
            tau = (t_us - self.t0_us) * 1e-6
            if tau > SETTLED * max(self.t_pos, self.t_psi):
                self.active = False
            else:
                k, e = decay(tau, self.t_pos), self.offset
                r[0] += e[0] * k
                r[1] += e[1] * k
                r[2] += e[2] * k
                r[3] += e[3] * decay(tau, self.t_psi)
        self.last = (r[0], r[1], r[2], r[3])
