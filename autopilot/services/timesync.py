"""TIMESYNC and PING, the link-timing services (mavlink.io time synchronisation and ping).

TIMESYNC: a request (tc1 = 0) is answered with tc1 = the vehicle's clock and ts1 mirrored unchanged; a
response (tc1 != 0) is someone else's answer and asks for nothing. The vehicle's clock is simulated time,
in nanoseconds: a client synchronising with it learns the offset of the simulation's clock, which is the one
the vehicle's timestamps (ATTITUDE.time_boot_ms, ...) are in.

PING (superseded by TIMESYNC, still sent by MAVSDK): a request (target system and component 0) is answered
with the same time_usec and seq, addressed to the requester; a PING addressed to someone is a response.
"""

from __future__ import annotations

from .events import Reply, reply


def timesync_reply(msg, sim_now_us: int) -> list[Reply]:
    """The answer to a TIMESYNC: [] unless it is a request."""
    if msg.tc1 != 0:
        return []
    return [reply("TIMESYNC", sim_now_us * 1000, msg.ts1)]


def ping_reply(msg) -> list[Reply]:
    """The answer to a PING: [] unless it is a request."""
    if msg.target_system != 0 or msg.target_component != 0:
        return []
    return [reply("PING", msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent())]


class LinkTiming:
    """TIMESYNC and PING as a service: answered whoever they are addressed to (a request names no target)."""

    handles = ("TIMESYNC", "PING")
    addressed = False

    def handle(self, msg, now_us: int) -> list[Reply]:
        return timesync_reply(msg, now_us) if msg.get_type() == "TIMESYNC" else ping_reply(msg)
