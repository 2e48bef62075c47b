"""The autopilot's watch on its link to the simulator (``heli-autopilot --link-timeout S``).

The autopilot's failsafes run in simulated time, and simulated time is the simulator's: when the link between
them goes down (two hosts, a cable, a router) the clock stands still with it, so no failsafe of the vehicle
can say so. On one host the launcher supervises both processes; across hosts nothing does, so this watch
ends the autopilot with a clear error once no state has come for ``timeout_s`` of wall time after the first
one. Off by default (the launcher's runs, where a paused simulator is the launcher's business).
"""

from __future__ import annotations

import logging
import sys
import time

import zenoh

from helisitl.protocol.constants import EXIT_TIMEOUT


class LinkLost(RuntimeError):
    """No state from the simulator for longer than the watch allows: the message names the link."""


class LinkWatch:
    """Whether the simulator has been silent too long: fed the count of states taken and the wall clock.
    ``describe()`` names the link for the error (it is called only then)."""

    def __init__(self, timeout_s: float, describe):
        if not timeout_s > 0:
            raise ValueError(f"the link timeout must be a positive number of seconds, got {timeout_s}")
        self.timeout_s, self._describe = timeout_s, describe
        self._taken, self._since = 0, None

    def silent_for(self, taken: int, now: float) -> float:
        """Wall seconds since the last new state (0.0 before the first: the watch starts with the flight)."""
        if taken != self._taken or self._since is None:
            self._taken, self._since = taken, now
            return 0.0
        return now - self._since if taken else 0.0

    def check(self, taken: int, now: float) -> bool:
        """False while the link lives (the autopilot's loop goes on); :class:`LinkLost` once it is silent too long."""
        silent = self.silent_for(taken, now)
        if silent >= self.timeout_s:
            raise LinkLost(f"no state from the simulator for {silent:.1f} s of wall time after {taken} states, on "
                           f"{self._describe()}: the link is down or the simulator stopped")  # fmt: skip
        return False


def describe_link(bus, simulator: str) -> str:
    """'the lockstep line from the simulator 1/220 (zenoh, via tcp/...)' of this process's ``bus``."""
    server = bus.local_server
    if server is not None and server.conn is not None:
        return f"the local lockstep line from the simulator {simulator}"
    via = f", via {', '.join(bus.config.connect)}" if bus.config.connect else ""
    return f"the lockstep line from the simulator {simulator} (zenoh{via})"


def stop_of(timeout_s: float | None, pilot, simulator: str):
    """The autopilot loop's ``stop``: never (``timeout_s`` None), else the watch on ``pilot``'s states
    (raising :class:`LinkLost`)."""
    if timeout_s is None:
        return lambda: False
    watch = LinkWatch(timeout_s, lambda: describe_link(pilot.bus, simulator))
    return lambda: watch.check(pilot.states_taken, time.monotonic())


def report(exc: LinkLost, bus) -> int:
    """Say the lost link (stderr and the run's log, which the recorder keeps if it can still be reached); the
    exit status."""
    print(f"heli-autopilot: stopped: {exc}", file=sys.stderr, flush=True)
    try:
        bus.log(f"stopped: {exc}", logging.ERROR)
    except zenoh.ZError:
        pass
    return EXIT_TIMEOUT
