"""The simulator's wall-clock pacing (simulator/pacing.py), times in and decisions out: how long a frame
waits under a speed cap, what a pacer that fell behind forgets, and the real-time factors it reports."""

import pytest

from simulator.pacing import CATCH_UP_S, RTF_WINDOW_S, Pacer, RateMeter


def test_a_frame_ahead_of_the_cap_sleeps_until_its_end_at_that_speed():
    pacer = Pacer(2.0, wall0=10.0)
    assert pacer.sleep_s(1.0, now=10.2) == pytest.approx(0.3)  # 1 simulated s at x2 ends at wall 10.5
    assert pacer.sleep_s(1.0, now=10.5) == 0.0


def test_a_small_lag_is_made_up_later():
    pacer = Pacer(1.0, wall0=0.0)
    assert pacer.sleep_s(1.0, now=1.0 + CATCH_UP_S / 2) == 0.0
    assert pacer.origin == 0.0  # kept: the next frames run without sleeping until the lag is made up


def test_a_pacer_far_behind_forgets_all_but_catch_up_s_of_the_lag():
    pacer = Pacer(1.0, wall0=0.0)
    assert pacer.sleep_s(1.0, now=3.0) == 0.0  # 2 s behind
    # the next frame, 1 simulated ms later and done at once, is at most CATCH_UP_S behind: no burst to catch up
    assert pacer.origin == pytest.approx(2.0 - CATCH_UP_S)
    assert pacer.sleep_s(1.0 + CATCH_UP_S + 0.001, now=3.0) == pytest.approx(0.001)


@pytest.mark.parametrize("speed", [0.0, -1.0, float("nan")])
def test_a_speed_cap_that_is_not_positive_is_refused(speed):
    with pytest.raises(ValueError, match="positive"):
        Pacer(speed, 0.0)


def test_the_live_factor_is_measured_over_a_window_and_the_run_factor_since_the_start():
    rates = RateMeter(wall0=0.0)
    assert rates.update(2_000_000, now=1.0) == (pytest.approx(2.0), pytest.approx(2.0))  # the first measure
    # within the window the live factor stays; the run's average moves on
    live, run = rates.update(3_000_000, now=1.0 + RTF_WINDOW_S / 2)
    assert live == pytest.approx(2.0) and run == pytest.approx(3.0 / 1.5)
    # a window later: over that window only (1 simulated s in 2 wall s)
    live, run = rates.update(3_000_000, now=3.0)
    assert live == pytest.approx(0.5) and run == pytest.approx(1.0)


def test_before_any_window_the_live_factor_is_the_run_factor():
    rates = RateMeter(wall0=5.0)
    assert rates.update(0, now=5.0) == (pytest.approx(0.0), pytest.approx(0.0))
