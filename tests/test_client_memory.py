"""Long-lived clients give back what a backlog took: glibc keeps freed memory in its arenas (a station that fell
behind on a loaded machine grew ~20 MB an hour without holding more objects); the station and the recorder trim
it as they poll, at most every 30 wall s (helisitl.transport.memory)."""

import ctypes.util
import time
from pathlib import Path

import pytest

from gcs.vehicle import Vehicle
from helisitl.transport import memory

glibc = pytest.mark.skipif(memory._TRIM is None, reason="no malloc_trim (not glibc)")


def rss_anon_kb() -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("RssAnon:"):
            return int(line.split()[1])
    raise AssertionError("no RssAnon in /proc/self/status")


def backlog_freed() -> list:
    """~100 MB of samples as a backlog leaves them: malloc'ed (> pymalloc's 512 bytes), every 64th kept."""
    held = [bytes(700) + k.to_bytes(4, "little") for k in range(150_000)]
    return held[::64]


@glibc
def test_a_trim_gives_the_freed_backlog_back():
    assert ctypes.util.find_library("c")
    kept = backlog_freed()
    before = rss_anon_kb()
    trim = memory.Trimmer(every_s=0.0)
    assert trim.maybe()
    given_back = before - rss_anon_kb()
    assert given_back > 20_000, f"only {given_back} kB given back"  # of ~100 MB freed
    assert len(kept) == 2344


def test_trims_are_at_most_every_period():
    trim = memory.Trimmer(every_s=3600.0)
    assert not trim.maybe() and trim.trims == 0


class Quiet:
    mav = None

    def poll(self):
        return []

    def close(self):
        pass


def test_a_station_trims_as_it_polls():
    vehicle = Vehicle(Quiet())
    vehicle._trimmer.every_s, vehicle._trimmer._next = 0.0, 0.0
    vehicle.pump()
    assert vehicle._trimmer.trims == (0 if memory._TRIM is None else 1)


def test_a_stations_telemetry_rings_stay_small_as_they_cycle(bus_pair):
    """A zenoh ring keeps resident every slot its head has walked over (a 4096-slot one ~1 MB after 4096
    samples, however few it held at once): a station's rings, cycled many times over, stay well under the
    soak's 5 MB bound."""
    from gcs.transport import BusTransport

    a, b = bus_pair  # a: system 1, component 1 (the autopilot's ids)
    transport = BusTransport(b, target_system=1)
    messages = [a.mav.local_position_ned_encode(0, 1.0, 2.0, 3.0, 0.0, 0.0, 0.0),
                a.mav.attitude_encode(0, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0),
                a.mav.global_position_int_encode(0, 1, 2, 3, 4, 0, 0, 0, 0),
                a.mav.system_time_encode(0, 0)]  # fmt: skip

    def cycle(n):
        got = 0
        for _ in range(n):
            for msg in messages:
                a.publish(msg)
            got += len(transport.poll())
        return got

    deadline = time.monotonic() + 30
    while cycle(10) == 0 and time.monotonic() < deadline:
        pass  # until the subscriptions are matched
    cycle(600)  # every ring once over (512 slots), and the allocator warm
    before = rss_anon_kb()
    assert cycle(6000) > 0  # each ring cycled ~12 times more
    grown = rss_anon_kb() - before
    assert grown < 1500, f"the station grew {grown} kB as its rings cycled"
