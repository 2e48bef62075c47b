"""The simulator's pacing by the wall clock, sans IO: times in, decisions out (the process sleeps and
publishes).

Real time (``--speed X``) is the same lockstep, paced: a frame that ends at simulated time t is not
finished before wall time t/X (ArduPilot's and PX4's SITL do the same); the speed only caps the rate.
When the stack cannot keep up, simulated time runs slower, and a pacer that fell behind does not race to
catch up afterwards: it forgets any lag beyond :data:`CATCH_UP_S` (a burst of frames faster than X would
break the cap that a user asked for). The achieved real-time factor is measured live, over at least
:data:`RTF_WINDOW_S` of wall time (:class:`RateMeter`), and since the start.
"""

CATCH_UP_S = 0.05  # a pacer behind the wall clock by more than this forgets the rest of the lag
RTF_WINDOW_S = 1.0  # wall seconds over which the live real-time factor is measured (at least)


class Pacer:
    """The wall-clock cap of ``speed`` times real time, from the wall-clock instant ``wall0``."""

    def __init__(self, speed: float, wall0: float):
        if not speed > 0:
            raise ValueError(f"the speed cap must be positive, not {speed!r}")
        self.speed = speed
        self.origin = wall0  # the wall instant simulated time 0 corresponds to (moves on when behind)

    def sleep_s(self, t_end_s: float, now: float) -> float:
        """Wall seconds to sleep before the frame that ends at simulated ``t_end_s`` is done, at wall
        instant ``now``: 0.0 when behind (and a lag beyond CATCH_UP_S is forgotten)."""
        ahead = self.origin + t_end_s / self.speed - now
        if ahead > 0:
            return ahead
        if ahead < -CATCH_UP_S:
            self.origin -= ahead + CATCH_UP_S  # behind: simulated time runs slower, no burst later
        return 0.0


class RateMeter:
    """The achieved real-time factor: live (over the last RTF_WINDOW_S of wall time or so) and since the
    start at wall instant ``wall0``."""

    def __init__(self, wall0: float):
        self.wall0 = wall0
        self._mark = (0, wall0)  # (simulated us, wall s) the live window starts at
        self.live: float | None = None  # None until a first window has been measured

    def since_start(self, t_us: int, now: float) -> float:
        return t_us * 1e-6 / max(now - self.wall0, 1e-9)

    def update(self, t_us: int, now: float) -> tuple[float, float]:
        """(live, since the start) at simulated ``t_us`` and wall ``now``; the live factor is the one
        since the start until a first window could be measured."""
        t0_us, wall0 = self._mark
        if now - wall0 >= RTF_WINDOW_S or self.live is None:
            if now > wall0 and t_us > t0_us:
                self.live = (t_us - t0_us) * 1e-6 / (now - wall0)
                self._mark = (t_us, now)
        run = self.since_start(t_us, now)
        return (self.live or run), run
