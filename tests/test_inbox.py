"""A blocking wait on an inbox (helisitl/transport/inbox.py) ends at its deadline: the bus's waker thread puts
the wake-up in time however the waits follow one another. A wait that began while the waker was between its
scan and its sleep used to be missed and woken up to 1 s late (a link down across hosts was then said as
0.62 s of silence after 2 s, the lockstep re-sends' first 20 ms became a second)."""

import time

import pytest
import zenoh

from helisitl.transport.inbox import Inbox, Waker

LATE_S = 0.25  # the bug's waits ended up to 1 s late; a loaded machine's scheduling stays well within this


@pytest.fixture
def inbox():
    conf = zenoh.Config()
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)
    waker = Waker(session)
    key = "heli-test/inbox/x"
    yield Inbox(session.declare_subscriber(key, zenoh.handlers.FifoChannel(64)), key, waker)
    waker.close()
    session.close()


def test_back_to_back_waits_of_doubling_timeouts_each_end_at_their_deadline(inbox):
    late = []
    for _ in range(60):
        for timeout in (0.002, 0.004, 0.008, 0.016, 0.032):  # the re-send schedule's doubling, shortened
            t0 = time.monotonic()
            assert inbox.wait(timeout) is None  # nothing is published: each wait times out
            late.append(time.monotonic() - t0 - timeout)
    assert min(late) >= 0.0  # never before its deadline
    assert max(late) < LATE_S, sorted(late)[-5:]
