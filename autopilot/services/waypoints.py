"""Waypoints to a smooth desired trajectory (pure: no I/O, no clock; the shell passes the time).

A mission is a list of :class:`Leg` (a target point in local NED, a yaw, a hold time, an
acceptance radius, the cruise speed). The vehicle flies each leg on a straight line, from rest
to rest, with the path length following a profile whose acceleration is a sin^2 bump:

    accelerate  a(tau) = A sin^2(pi tau / Ta)   for Ta = 2 v / A   (v from 0 to the cruise speed v)
    cruise      a = 0 at speed v
    decelerate  the mirror image of the acceleration

so position, velocity and acceleration are continuous everywhere (the acceleration is zero at
both ends of every leg, and legs meet at rest), the speed never exceeds the leg's speed limit
and the acceleration never exceeds ``Limits.accel``. A leg too short to reach the cruise speed
peaks at v = sqrt(A L / 2). Yaw follows its own profile of the same shape with the yaw limits,
straight from the old to the new heading without wrapping through +-180 deg (the psi bounds
are usually +-180 deg, and the SPA must never see the desired yaw jump across them).

The result passes through the SPA like any desired signal: a leg inside the SPA margin is
clamped by it, which is why a leg counts as reached when the vehicle is within the acceptance
radius of the *safe* (SPA-clamped) target, after the desired trajectory has arrived there.
Then the hold time runs, then the next leg starts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

DEFAULT_ACCEPTANCE_M = 0.5
STALL_WARNING_S = 30.0  # desired arrived but the vehicle not within the radius for this long


@dataclass(frozen=True)
class Limits:
    speed: float = 3.0  # m/s, cruise speed (DO_CHANGE_SPEED changes it)
    accel: float = 1.0  # m/s^2
    yaw_rate: float = math.radians(30.0)  # rad/s
    yaw_accel: float = math.radians(30.0)  # rad/s^2


@dataclass(frozen=True)
class Leg:
    """One point to fly to. ``seq`` is the mission item it came from (reported when reached)."""

    seq: int
    target: tuple[float | None, float | None, float]  # NED, m (None: where the leg starts)
    yaw: float | None = None  # rad; None keeps the heading
    hold_s: float = 0.0
    acceptance_m: float = DEFAULT_ACCEPTANCE_M
    speed: float | None = None  # m/s; None: the limits' cruise speed
    is_land: bool = False


@dataclass(frozen=True)
class Profile:
    """Rest-to-rest motion over ``length`` with peak speed ``v`` and peak acceleration ``a``."""

    length: float
    v: float
    a: float

    @classmethod
    def plan(cls, length: float, v_max: float, a_max: float) -> Profile:
        if length <= 0.0:
            return cls(0.0, 0.0, a_max)
        v = min(v_max, math.sqrt(a_max * length / 2.0))
        return cls(length, v, a_max)

    @property
    def ramp_s(self) -> float:
        return 2.0 * self.v / self.a if self.length > 0 else 0.0

    @property
    def duration(self) -> float:
        if self.length <= 0.0:
            return 0.0
        ta = self.ramp_s
        return 2.0 * ta + (self.length - self.v * ta) / self.v

    def _ramp(self, tau: float) -> tuple[float, float, float]:
        """Distance, speed, acceleration tau seconds into the acceleration phase."""
        ta, a = self.ramp_s, self.a
        k = 2.0 * math.pi / ta
        s = 0.5 * a * (0.5 * tau * tau - (1.0 - math.cos(k * tau)) / (k * k))
        v = 0.5 * a * (tau - math.sin(k * tau) / k)
        acc = 0.5 * a * (1.0 - math.cos(k * tau))
        return s, v, acc

    def at(self, tau: float) -> tuple[float, float, float]:
        """Distance along the path, speed and acceleration at tau seconds after the start."""
        if self.length <= 0.0 or tau <= 0.0:
            return 0.0, 0.0, 0.0
        total, ta = self.duration, self.ramp_s
        if tau >= total:
            return self.length, 0.0, 0.0
        if tau <= ta:
            return self._ramp(tau)
        if tau <= total - ta:
            return self.v * ta / 2.0 + self.v * (tau - ta), self.v, 0.0
        s, v, acc = self._ramp(total - tau)
        return self.length - s, v, -acc


@dataclass(frozen=True)
class Segment:
    """The straight flight from ``start`` to ``end`` beginning at ``t0`` (s, simulated)."""

    t0: float
    start: tuple[float, float, float]
    end: tuple[float, float, float]
    psi0: float
    psi1: float
    path: Profile
    turn: Profile

    @classmethod
    def plan(cls, t0, start, end, psi0, psi1, speed, limits: Limits) -> Segment:
        length = math.dist(start, end)
        return cls(t0, tuple(start), tuple(end), psi0, psi1, Profile.plan(length, speed, limits.accel),
                   Profile.plan(abs(psi1 - psi0), limits.yaw_rate, limits.yaw_accel))  # fmt: skip

    @property
    def t_end(self) -> float:
        return self.t0 + max(self.path.duration, self.turn.duration)

    def position(self, t: float) -> tuple[float, float, float]:
        s, _, _ = self.path.at(t - self.t0)
        if self.path.length <= 0.0:
            return self.end
        f = s / self.path.length
        return tuple(a + f * (b - a) for a, b in zip(self.start, self.end, strict=True))

    def derivatives(self, t: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """Velocity and acceleration vectors (for tests and telemetry)."""
        _, v, a = self.path.at(t - self.t0)
        if self.path.length <= 0.0:
            return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        u = [(b - x) / self.path.length for x, b in zip(self.start, self.end, strict=True)]
        return tuple(v * c for c in u), tuple(a * c for c in u)

    def yaw(self, t: float) -> float:
        s, _, _ = self.turn.at(t - self.t0)
        if self.turn.length <= 0.0:
            return self.psi1
        return self.psi0 + math.copysign(s, self.psi1 - self.psi0)


def wrap_pi(angle: float) -> float:
    """Into (-pi, pi]."""
    a = math.fmod(angle + math.pi, 2.0 * math.pi)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi


def safe_point(target, low, up, h: float) -> tuple[float, ...]:
    """The target as the SPA would pass it: clamped into each bound shrunk by h (up - low)."""
    out = []
    for value, lo, hi in zip(target, low, up, strict=True):
        eps = h * (hi - lo)
        out.append(min(max(value, lo + eps), hi - eps))
    return tuple(out)


@dataclass
class Event:
    kind: str  # "current" (a new item is being flown), "reached", "complete", "stalled"
    seq: int


@dataclass
class MissionRun:
    """Flies a list of legs: call :meth:`desired` every control step with the time and the
    vehicle's position; it returns the desired (x, y, z, psi) and the events of that step."""

    legs: list[Leg]
    limits: Limits = field(default_factory=Limits)
    index: int = 0
    segment: Segment | None = None
    speed: float | None = None
    reached_at: float | None = None
    arrived_at: float | None = None
    stall_warned: bool = False
    done: bool = False
    point: tuple[float, float, float] = (0.0, 0.0, 0.0)
    heading: float = 0.0

    def start(self, t: float, point, heading: float, index: int = 0) -> list[Event]:
        """Begin (or restart) at leg ``index`` from ``point`` at rest, heading ``heading``."""
        self.point, self.heading = tuple(float(v) for v in point), float(heading)
        self.index, self.done = index, False
        return self._begin_leg(t)

    def _begin_leg(self, t: float) -> list[Event]:
        self.reached_at = self.arrived_at = None
        self.stall_warned = False
        if self.index >= len(self.legs):
            self.done, self.segment = True, None
            return [Event("complete", self.legs[-1].seq if self.legs else 0)]
        leg = self.legs[self.index]
        if leg.speed is not None:
            self.speed = leg.speed
        psi1 = self.heading if leg.yaw is None else wrap_pi(leg.yaw)
        speed = self.speed or self.limits.speed
        if leg.is_land:  # descend slowly: the last metres of a landing are the delicate ones
            speed = min(speed, 0.5)
        # x or y None ("where you are", e.g. a LAND at lat = lon = 0): the point the leg starts from
        target = tuple(p if v is None else float(v) for v, p in zip(leg.target, self.point, strict=True))
        self.segment = Segment.plan(t, self.point, target, self.heading, psi1, speed, self.limits)
        return [Event("current", leg.seq)]

    @property
    def current_seq(self) -> int | None:
        return None if self.done or not self.legs else self.legs[self.index].seq

    def desired(self, t: float, position, low, up, h: float) -> tuple[tuple[float, float, float, float], list]:
        if self.done or self.segment is None:
            return (*self.point, self.heading), []
        seg, leg = self.segment, self.legs[self.index]
        pos, psi = seg.position(t), seg.yaw(t)
        events: list[Event] = []
        if t >= seg.t_end:
            if self.arrived_at is None:
                self.arrived_at = t
            if self.reached_at is None:
                goal = safe_point(seg.end, low, up, h)
                if math.dist(position, goal) <= leg.acceptance_m:
                    self.reached_at = t
                    events.append(Event("reached", leg.seq))
                elif t - self.arrived_at >= STALL_WARNING_S and not self.stall_warned:
                    self.stall_warned = True
                    events.append(Event("stalled", leg.seq))
            if self.reached_at is not None and t - self.reached_at >= leg.hold_s:
                self.point, self.heading = seg.end, seg.psi1
                self.index += 1
                events += self._begin_leg(t)
        return (*pos, psi), events
