"""The closed loop in one process: plant and controller cores, the wire in between.

Each plant step k (t = k dt, stamped in integer microseconds like the lockstep contract); the
controller runs at the steps with k % N == 0 (N = ``scenario.control_every``, from ``[run]
control_rate_hz``; 1 by default), with its own dt = N dt, and the plant holds its command for N
steps (a control frame):

    meas  = measure(x)                      plant state -> ODOMETRY floats -> float32 -> state  (k % N == 0)
    refs  = references at t                 desired signals and bounds                          (k % N == 0)
    cmd   = controller(meas, refs)          already through the float32 HIL_ACTUATOR_CONTROLS   (k % N == 0)
    truth = d1, d2, Delta f at (x, cmd, t)  for the observer metrics (HELI_SIM_TRUTH)           (k % N == 0)
    x     = plant_step(x, cmd, t, dt, w_k)  w_k: row k of the seeded standard-normal draws      (every k)

(at a frame step truth and step are one call: d1, d2 and the thrust direction evaluated once)

The log has one row per control frame, as the multi-process run's log has one state, command,
truth and controller record per frame.

One loop body flies every controller (:func:`helisitl.run.loop_body.frame_loop`): :func:`closed_loop` is it
with a shipped controller (what Monte Carlo calls too), :mod:`helisitl.run.inprocess_user` with a user's.

The same functions run inside heli-sim and heli-autopilot, so with the same seed the
multi-process run reproduces this one. Logged values are float32, as the wire carries them.
The loop stops early when the vehicle is lost (non-finite state or more than 1 km away).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from autopilot.laws.controller import (
    O_ALOW,
    O_ATT_R,
    O_AUP,
    O_D1,
    O_D2,
    O_FLS1,
    O_FLS2,
    O_PLOW,
    O_POS_C,
    O_POS_D,
    O_POS_R,
    O_PUP,
    O_Z3,
    OUT_SIZE,
    new_buffers,
)
from autopilot.laws.gains import FIELDS, discretisation_problems
from helisitl.core.jit import njit
from helisitl.core.scenario import ScenarioError
from helisitl.core.signal_eval import evaluate_references  # noqa: F401 - bench/profile_core.py times it from here
from simulator.dynamics import STATE_SIZE

from .loop_body import NO_SCORES, frame_loop

CHUNK_S = 5.0  # simulated seconds per compiled call (progress granularity)


def noise(seed: int, n_steps: int) -> np.ndarray:
    """The standard-normal draws of a run: row k drives step k (dW = sqrt(dt) * row)."""
    return np.random.default_rng(seed).standard_normal((n_steps, 6))


@njit
def closed_loop(k_begin, k_end, x, ctrl, dt_us, every, ref_table, gains, plant, draws, log_meas, log_out,
                log_truth, log_cmd, scores):  # fmt: skip
    """:func:`frame_loop` with a shipped controller whose buffers are ``ctrl`` = (state, cmd, out, work)
    (:func:`autopilot.laws.controller.new_buffers`) and ``gains``."""
    state, cmd, out, work = ctrl
    signals, signal_log = np.zeros(0), np.zeros((0, 0), np.float32)  # a shipped controller publishes none
    return frame_loop(k_begin, k_end, x, (gains, state, work), cmd, out, signals, dt_us, every, ref_table, plant,
                      draws, log_meas, log_out, log_truth, log_cmd, signal_log, scores)  # fmt: skip


@dataclass
class RunLog:
    """Per-control-frame arrays of a run, float32 like the wire (t in s, float64; dt: the frame period)."""

    t: np.ndarray
    meas: np.ndarray  # (N, 12) measured state, layout of simulator.dynamics
    out: np.ndarray  # (N, OUT_SIZE) controller internals, layout of autopilot.controller
    truth: np.ndarray  # (N, 12) d1, d2, Delta f_V, Delta f_mu
    cmd: np.ndarray  # (N, 4) applied command
    lost: bool
    dt: float
    torque_max: float | None = None  # the controller's torque limit, N m (for the time-at-limit metric)
    control_every: int = 1  # plant steps per controller frame
    signals: dict | None = None  # a user's controller's published signals, name -> (N,) (autopilot.api)
    controller_faults: dict | None = None  # a user's controller's faults, kind -> frames (held commands)


def run(scenario, duration: float | None = None, seed: int | None = None, gains=None, progress=None) -> RunLog:
    """Fly ``scenario`` in this process and return its log (one row per control frame); ``progress(t_sim)``
    is called per chunk. ``gains`` (default: the scenario's) must be stable at the scenario's controller
    rate (ScenarioError otherwise, as the scenario's own are checked when it is assembled)."""
    duration = scenario.duration if duration is None else duration
    gains = scenario.gains if gains is None else gains
    problems = discretisation_problems(gains, scenario.control_dt_us * 1e-6)
    if problems:
        raise ScenarioError(f"{scenario.source}: run.control_rate_hz: controller at {scenario.control_rate_hz:g} Hz: "
                            + "; ".join(problems))  # fmt: skip
    seed = scenario.seed if seed is None else seed
    from autopilot import plugins

    law = plugins.new_law(scenario.controller_name, scenario.controller.get(scenario.controller_name),
                          scenario.controller_overrides, gains)  # fmt: skip
    n = int(round(duration / scenario.dt))
    every = scenario.control_every
    if not isinstance(law, plugins.BuiltinLaw):  # a user's controller: its own loop, the same plant and frames
        from . import inprocess_user

        chunk = every * max(1, int(round(CHUNK_S / scenario.dt / every)))
        done, logs, signals, faults = inprocess_user.fly(scenario, law, gains, noise(seed, n), n, chunk, progress)
        t = (np.arange(logs[0].shape[0], dtype=np.int64) * scenario.control_dt_us) * 1e-6
        return RunLog(t, *logs, lost=done < n, dt=scenario.control_dt_us * 1e-6, torque_max=float(gains.torque_max),
                      control_every=every, signals=signals, controller_faults=faults)  # fmt: skip
    frames = -(-n // every)
    logs = (np.zeros((frames, STATE_SIZE), np.float32), np.zeros((frames, OUT_SIZE), np.float32),
            np.zeros((frames, 12), np.float32), np.zeros((frames, 4), np.float32))  # fmt: skip
    x = scenario.x0.copy()
    ctrl = new_buffers()
    draws = noise(seed, n)
    table = scenario.reference_table()
    chunk = every * max(1, int(round(CHUNK_S / scenario.dt / every)))
    done = 0
    while done < n:
        end = min(n, done + chunk)
        reached = closed_loop(done, end, x, ctrl, scenario.dt_us, every, table, gains, scenario.plant, draws,
                              *logs, NO_SCORES)  # fmt: skip
        if progress is not None:
            progress(reached * scenario.dt)
        if reached < end:
            done = reached
            break
        done = end
    rows = -(-done // every)
    t = (np.arange(rows, dtype=np.int64) * scenario.control_dt_us) * 1e-6
    return RunLog(t, *(a[:rows] for a in logs), lost=done < n, dt=scenario.control_dt_us * 1e-6,
                  torque_max=float(gains.torque_max), control_every=every)  # fmt: skip


def series_from_runlog(log) -> dict:
    """The named series of an in-process :class:`~helisitl.run.inprocess.RunLog`."""
    o, tr = log.out.astype(np.float64), log.truth.astype(np.float64)
    return {
        "t": log.t,
        "dt": log.dt,
        "lost": log.lost,
        "state": np.hstack((log.meas[:, 0:3], log.meas[:, 6:9])),
        "ref": np.hstack((o[:, O_POS_R : O_POS_R + 3], o[:, O_ATT_R : O_ATT_R + 3])),
        "low": np.hstack((o[:, O_PLOW : O_PLOW + 3], o[:, O_ALOW : O_ALOW + 3])),
        "up": np.hstack((o[:, O_PUP : O_PUP + 3], o[:, O_AUP : O_AUP + 3])),
        "thrust": log.cmd[:, 0].astype(np.float64),
        "torque": log.cmd[:, 1:4].astype(np.float64),
        "d1_hat": o[:, O_D1 : O_D1 + 3],
        "d2_hat": o[:, O_D2 : O_D2 + 3],
        "d1_lumped": tr[:, 0:3] + tr[:, 6:9] - o[:, O_FLS1 : O_FLS1 + 3],
        "d2_lumped": tr[:, 3:6] + tr[:, 9:12] - o[:, O_FLS2 : O_FLS2 + 3],
        # issue 13: P_c, P_d, Omega - delta3, body rates
        "pos_c": o[:, O_POS_C : O_POS_C + 3],
        "pos_d": o[:, O_POS_D : O_POS_D + 3],
        "z3": o[:, O_Z3 : O_Z3 + 3],
        "rates": log.meas[:, 9:12].astype(np.float64),
        # the run's torque limit; a RunLog built without one gets the wire's default full scale, as a log does
        "torque_max": getattr(log, "torque_max", None) or FIELDS["torque_fullscale"],
    }
