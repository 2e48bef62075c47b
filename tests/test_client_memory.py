"""Long-lived clients give back what a backlog took: glibc keeps freed memory in its arenas (a station that fell
behind on a loaded machine grew ~20 MB an hour without holding more objects); the station and the recorder trim
it as they poll, at most every 30 wall s (helisitl.transport.memory)."""

import ctypes.util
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
