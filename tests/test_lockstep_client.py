"""The two ends of the lockstep exchange (helisitl/transport/lockstep.py) without a bus: the line is a
script of answers and time a fake clock, so each decision (re-send, give up, stale, hold, answer again)
is checked on its own, with the frames that went on the line and the counters that say so."""

import types

import pytest

from helisitl.transport import lockstep as ls
from helisitl.transport.lockstep import RESEND_FIRST_S, LockstepAnswerer, LockstepRequester, PeerSilent

STAMP = 0  # the answers' values here: (stamp, payload)


class Clock:
    def __init__(self):
        self.now = 100.0

    def monotonic(self):
        return self.now


class ScriptedAnswers:
    """``wait(timeout)``/``try_recv()`` over a script: each item is ``(delay_s, values)`` (the answer comes
    ``delay_s`` wall seconds after the look starts) or ``None`` (nothing comes: the wait times out)."""

    def __init__(self, clock: Clock, script):
        self.clock, self.script, self.waits, self.polls = clock, list(script), [], 0

    def wait(self, timeout):
        self.waits.append(timeout)
        if self.script and self.script[0] is not None and self.script[0][0] <= timeout:
            delay, values = self.script.pop(0)
            self.clock.now += delay
            return values
        if self.script and self.script[0] is None:
            self.script.pop(0)
        elif self.script:  # an answer later than this wait: part of its delay is spent
            delay, values = self.script[0]
            self.script[0] = (delay - timeout, values)
        self.clock.now += timeout
        return None

    def try_recv(self):
        self.polls += 1
        if self.script and self.script[0] is not None and self.script[0][0] <= 0:
            return self.script.pop(0)[1]
        self.clock.now += 0.0005  # a look costs a little wall time
        if self.script and self.script[0] is not None:
            self.script[0] = (self.script[0][0] - 0.0005, self.script[0][1])
        return None


@pytest.fixture
def clock(monkeypatch):
    clock = Clock()
    monkeypatch.setattr(ls, "time", types.SimpleNamespace(monotonic=clock.monotonic, sleep=None))
    return clock


def requester(answers, **kw):
    put = []
    counters = {"resends": 0, "stale": 0, "held": 0}
    req = LockstepRequester(put.append, answers, counters, stamp=STAMP, **kw)
    return req, put, counters


def test_an_answer_echoing_the_stamp_is_returned_and_nothing_is_resent(clock):
    answers = ScriptedAnswers(clock, [(0.001, (5000, "cmd"))])
    req, put, counters = requester(answers)
    req.send(b"state@5000")
    assert req.await_answer(5000, clock.now) == (5000, "cmd")
    assert put == [b"state@5000"] and counters == {"resends": 0, "stale": 0, "held": 0}


def test_silence_resends_the_same_frame_first_soon_then_doubling_up_to_the_resend_period(clock):
    answers = ScriptedAnswers(clock, [None] * 6 + [(0.0, (7, "cmd"))])
    req, put, counters = requester(answers, resend_s=0.5, max_silent=10)
    req.send(b"state@7")
    assert req.await_answer(7, clock.now) == (7, "cmd")
    assert answers.waits == [RESEND_FIRST_S, 0.04, 0.08, 0.16, 0.32, 0.5, 0.5]
    assert put == [b"state@7"] * 7 and counters["resends"] == 6  # the same frame (and sequence number) again


def test_a_resend_period_below_the_first_resend_caps_every_wait():
    req, _, _ = requester(types.SimpleNamespace(wait=None, try_recv=None), resend_s=0.005)
    assert req.first_wait() == 0.005 and req.next_wait(0.005) == 0.005


def test_answers_to_other_stamps_are_counted_stale_and_skipped(clock):
    answers = ScriptedAnswers(clock, [(0.0, (3, "old")), (0.0, (1, "older")), (0.0, (4, "cmd"))])
    req, put, counters = requester(answers)
    req.send(b"state@4")
    assert req.await_answer(4, clock.now) == (4, "cmd")
    assert counters == {"resends": 0, "stale": 2, "held": 0} and put == [b"state@4"]


class Gone(Exception):
    pass


def test_max_silent_resend_periods_of_silence_end_the_exchange_with_the_callers_error(clock):
    answers = ScriptedAnswers(clock, [None] * 100)
    req, put, counters = requester(answers, resend_s=0.1, max_silent=3,
                                   silent_error=lambda t_us, s: Gone(f"{t_us} after {s:.2f}"))  # fmt: skip
    req.send(b"s")
    with pytest.raises(Gone, match=r"^9 after 0\.34$"):  # the first silence past 3 x 0.1 s
        req.await_answer(9, clock.now)
    assert answers.waits == pytest.approx([0.02, 0.04, 0.08, 0.1, 0.1])
    assert counters["resends"] == 4 and put == [b"s"] * 5
    assert req.gives_up(0.3) and not req.gives_up(0.29)


class LateWakes(ScriptedAnswers):
    """Every wait that times out ends ``late_s`` after its timeout (a late wake-up, a loaded machine)."""

    late_s = 0.3

    def wait(self, timeout):
        values = super().wait(timeout)
        if values is None:
            self.clock.now += self.late_s
        return values


def test_the_silence_said_and_given_up_on_is_the_wall_clocks_not_the_sum_of_the_waits(clock):
    answers = LateWakes(clock, [None, None, (0.001, (3, "cmd"))])
    said = []
    req, _, _ = requester(answers, resend_s=0.5, on_quiet=lambda t, s, back: said.append((t, round(s, 3), back)))
    req.send(b"s")
    assert req.await_answer(3, clock.now) == (3, "cmd")
    # waits of 0.02 and 0.04 s each ended 0.3 s late: 0.66 s of silence, said once, then the answer after 0.661
    assert said == [(3, 0.66, False), (3, 0.661, True)]
    answers = LateWakes(clock, [None] * 100)
    req, _, counters = requester(answers, resend_s=0.1, max_silent=3,
                                 silent_error=lambda t_us, s: Gone(f"{t_us} after {s:.2f}"))  # fmt: skip
    req.send(b"s")
    with pytest.raises(Gone, match=r"^9 after 0\.32$"):  # given up on at the first wall-clock silence past 0.3 s
        req.await_answer(9, clock.now)
    assert counters["resends"] == 0


def test_the_default_silence_error_is_peer_silent(clock):
    req, _, _ = requester(ScriptedAnswers(clock, [None] * 100), resend_s=0.02, max_silent=2)
    req.send(b"s")
    with pytest.raises(PeerSilent, match="no answer for t = 1.000 s"):
        req.await_answer(1_000_000, clock.now)


def test_with_a_deadline_an_answer_seen_in_time_is_taken(clock):
    answers = ScriptedAnswers(clock, [(0.003, (2, "cmd"))])
    req, put, counters = requester(answers, deadline_s=0.01)
    req.send(b"s")
    assert req.await_answer(2, clock.now) == (2, "cmd")
    assert counters == {"resends": 0, "stale": 0, "held": 0}


def test_with_a_deadline_a_frame_not_answered_in_time_is_held_and_never_resent(clock):
    sent = clock.now
    answers = ScriptedAnswers(clock, [])
    req, put, counters = requester(answers, deadline_s=0.01)
    req.send(b"s")
    assert req.await_answer(2, sent) is None
    assert counters == {"resends": 0, "stale": 0, "held": 1} and put == [b"s"]
    assert answers.waits[0] == pytest.approx(0.01 - ls.DEADLINE_SPIN_S) and answers.polls > 0  # the rest polled
    assert clock.now >= sent + 0.01


def test_with_a_deadline_the_late_answer_of_a_held_frame_is_stale(clock):
    # frame 1 held; its answer comes during frame 2's look, then frame 2's own answer
    answers = ScriptedAnswers(clock, [(0.012, (1, "late")), (0.0, (2, "cmd"))])
    req, _, counters = requester(answers, deadline_s=0.01)
    assert req.await_answer(1, clock.now) is None
    assert req.await_answer(2, clock.now) == (2, "cmd")
    assert counters == {"resends": 0, "stale": 1, "held": 1}


def test_the_blocking_part_of_a_deadline_wait_leaves_the_last_ms_to_polling():
    assert LockstepRequester.blocking_wait(0.010) == pytest.approx(0.010 - ls.DEADLINE_SPIN_S)
    assert LockstepRequester.blocking_wait(ls.DEADLINE_SPIN_S) == 0.0
    assert LockstepRequester.blocking_wait(-1.0) == 0.0


def answerer():
    put, logged = [], []
    end = LockstepAnswerer(lambda values: b"frame:" + repr(values).encode(), put.append,
                           lambda frame, t_us: logged.append((t_us, frame)))  # fmt: skip
    return end, put, logged


def test_each_state_is_answered_once_on_the_line_and_in_the_log():
    end, put, logged = answerer()
    end.answer(10, (10, 0.5))
    end.answer(20, (20, 0.7))
    assert put == [b"frame:(10, 0.5)", b"frame:(20, 0.7)"] and [t for t, _ in logged] == [10, 20]
    assert end.last_us == 20 and end.stale == 0


def test_a_resent_state_gets_the_same_frame_again_not_logged_twice():
    end, put, logged = answerer()
    end.answer(10, (10, 0.5))
    assert end.on_repeat(10, 10) is False  # answered here: nothing left for the caller
    assert put == [b"frame:(10, 0.5)"] * 2 and len(logged) == 1 and end.stale == 0


def test_an_older_state_is_stale_and_not_answered():
    end, put, logged = answerer()
    end.answer(20, (20, 0.5))
    assert end.on_repeat(10, 20) is False
    assert end.stale == 1 and put == [b"frame:(20, 0.5)"] and len(logged) == 1


def test_a_resent_state_whose_answer_was_overtaken_is_answered_anew_by_the_caller():
    # the last answer went to a later clock tick (a held command): the re-sent state needs its own
    end, put, _ = answerer()
    end.answer(10, (10, 0.5))
    end.answer(30, (30, 0.0))
    assert end.on_repeat(10, 10) is True and put == [b"frame:(10, 0.5)", b"frame:(30, 0.0)"]
