"""The desired point across switches of its source (autopilot/services/transition.py): continuous at every
switch, gone to the new source in the time the limits allow, and a storm of switches no faster than one."""

import math

import numpy as np
import pytest

from autopilot.services.transition import SETTLED, T_MIN_S, Transition, decay
from autopilot.services.waypoints import Limits

DT_US = 4000  # the control period at 250 Hz


def _fly(transition, sources, points, t0_us=0):
    """The blended X, Y, Z, psi at each step; ``sources[i]`` names where ``points[i]`` came from."""
    out = []
    for i, (source, point) in enumerate(zip(sources, points, strict=True)):
        r = np.array([*point, 0.0])
        transition.apply(t0_us + i * DT_US, source, r)
        out.append(r[:4].copy())
    return np.array(out)


def test_the_first_step_takes_the_source_as_it_is_and_an_unchanged_source_passes_through():
    t = Transition()
    out = _fly(t, ["trajectory"] * 50, [(1.0 + 0.01 * i, 2.0, -10.0, 0.3) for i in range(50)])
    assert np.array_equal(out[:, 0], [1.0 + 0.01 * i for i in range(50)]) and not t.active


def test_a_switch_keeps_the_point_and_reaches_the_new_source_within_the_acceleration_limit():
    limits = Limits()
    t = Transition(limits)
    n = 5000  # 20 s
    sources = ["hold"] * 10 + ["trajectory"] * (n - 10)
    points = [(0.75, -0.3, -10.2, 0.2)] * 10 + [(0.0, 0.0, -10.0, 0.0)] * (n - 10)
    out = _fly(t, sources, points)
    e0 = math.dist((0.75, -0.3, -10.2), (0.0, 0.0, -10.0))
    speed = np.linalg.norm(np.diff(out[:, :3], axis=0), axis=1).max() / (DT_US * 1e-6)
    assert speed <= math.sqrt(e0 * limits.accel) / math.e * 1.01  # no jump at the switch: 0.33 m/s at most
    assert np.abs(np.diff(out[:, 3])).max() < 1e-3
    accel = np.linalg.norm(np.diff(out[:, :3], 2, axis=0), axis=1).max() / (DT_US * 1e-6) ** 2
    assert accel <= limits.accel * 1.01
    assert np.allclose(out[-1], (0.0, 0.0, -10.0, 0.0), atol=1e-6) and not t.active  # there, and done


def test_a_large_offset_moves_at_the_limits_acceleration_not_faster():
    t = Transition()
    out = _fly(t, ["a"] + ["b"] * 2000, [(20.0, 0.0, -10.0, 0.0)] + [(0.0, 0.0, -10.0, 0.0)] * 2000)
    accel = np.abs(np.diff(out[:, 0], 2)).max() / (DT_US * 1e-6) ** 2
    assert accel == pytest.approx(Limits().accel, rel=0.02)
    assert np.abs(np.diff(out[:, 0])).max() / (DT_US * 1e-6) <= math.sqrt(20.0 * Limits().accel) / math.e * 1.01


def test_a_storm_of_switches_moves_the_point_no_faster_than_one_switch():
    """Trajectory and hold alternating every 16 ms (the fuzzer's storm): the desired point barely moves."""
    t = Transition()
    sources, points = [], []
    for i in range(1000):
        hold = (i // 4) % 2 == 1
        sources.append(("hold", i // 8) if hold else "trajectory")  # every hold takes the point again
        points.append((0.3, 0.3, -10.0, 0.05) if hold else (0.0, 0.0, -10.0, 0.0))
    out = _fly(t, sources, points)
    speed = np.linalg.norm(np.diff(out[:, :3], axis=0), axis=1) / (DT_US * 1e-6)
    assert speed.max() < 0.3  # m/s; the raw sources jump 0.42 m every 16 ms


def test_psi_is_never_wrapped_through_the_bounds():
    t = Transition()
    out = _fly(t, ["a"] + ["b"] * 2000, [(0.0, 0.0, -10.0, 3.1)] + [(0.0, 0.0, -10.0, -3.1)] * 2000)
    assert out[:, 3].max() <= 3.1 and out[:, 3].min() >= -3.1 - 1e-12 and np.all(np.diff(out[:, 3]) <= 0)


def test_reset_forgets_the_last_point_and_non_finite_offsets_are_not_blended():
    t = Transition()
    _fly(t, ["a", "a"], [(5.0, 0.0, -10.0, 0.0)] * 2)
    t.reset()
    out = _fly(t, ["b"], [(0.0, 0.0, -10.0, 0.0)])
    assert out[0, 0] == 0.0 and not t.active
    _fly(t, ["c"], [(math.nan, 0.0, -10.0, 0.0)])
    out = _fly(t, ["d"], [(1.0, 0.0, -10.0, 0.0)], t0_us=DT_US)
    assert out[0, 0] == 1.0 and not t.active


def test_the_decay_starts_flat_and_ends():
    assert decay(0.0, T_MIN_S) == 1.0
    assert (decay(1e-4, T_MIN_S) - 1.0) / 1e-4 == pytest.approx(0.0, abs=1e-3)
    assert decay(SETTLED * T_MIN_S, T_MIN_S) < 1e-7
