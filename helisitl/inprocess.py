"""The closed loop in one process: plant and controller cores, the wire in between.

Each step k (t = k dt, stamped in integer microseconds like the lockstep contract):

    meas  = measure(x)                      plant state -> ODOMETRY floats -> float32 -> state
    refs  = references at t                 desired signals and bounds
    cmd   = controller(meas, refs)          already through the float32 HIL_ACTUATOR_CONTROLS
    truth = d1, d2, Delta f at (x, cmd, t)  for the observer metrics (HELI_SIM_TRUTH)
    x     = plant_step(x, cmd, t, dt, w_k)  w_k: row k of the seeded standard-normal draws
            (truth and step in one call: d1, d2 and the thrust direction evaluated once)

The same functions run inside heli-sim and heli-autopilot, so with the same seed the
multi-process run reproduces this one. Logged values are float32, as the wire carries them.
The loop stops early when the vehicle is lost (non-finite state or more than 1 km away).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from autopilot.controller import OUT_SIZE, REF_SIZE, new_buffers, run_step
from simulator.dynamics import STATE_SIZE, step_and_truth_into, step_into

from .jit import njit
from .run import online_metrics
from .signals import evaluate
from .wire_state import ODOMETRY_FIELDS, measure

LOST_DISTANCE = 1000.0
NO_SCORES = (np.zeros(0), np.zeros((0, online_metrics.SCRATCH_WIDTH)), np.zeros((0, online_metrics.SCRATCH_WIDTH)))
CHUNK_S = 5.0  # simulated seconds per compiled call (progress granularity)


def noise(seed: int, n_steps: int) -> np.ndarray:
    """The standard-normal draws of a run: row k drives step k (dW = sqrt(dt) * row)."""
    return np.random.default_rng(seed).standard_normal((n_steps, 6))


@njit
def evaluate_references(table, t, refs):
    for i in range(table.shape[0]):
        refs[i] = evaluate(table[i], t)


@njit
def lost(x):
    for i in range(STATE_SIZE):
        if not np.isfinite(x[i]):
            return True
    return abs(x[0]) > LOST_DISTANCE or abs(x[1]) > LOST_DISTANCE or abs(x[2]) > LOST_DISTANCE


@njit
def closed_loop(k_begin, k_end, x, ctrl, dt_us, ref_table, gains, plant, draws, log_meas, log_out, log_truth,
                log_cmd, scores):  # fmt: skip
    """Run steps k_begin..k_end-1 from plant state ``x`` (updated in place) and controller buffers
    ``ctrl`` = (state, cmd, out, work); fills the log rows and returns the index reached.

    Either log or score: empty log arrays (0 rows) skip the log; ``scores`` = (acc, err, hodo) of
    :mod:`helisitl.run.online_metrics` (empty arrays: no scoring) gathers the metrics instead."""
    state, cmd, out, work = ctrl
    logging = log_meas.shape[0] > 0
    acc, err, hodo = scores
    scoring = acc.shape[0] > 0
    x_next = np.empty(STATE_SIZE)
    meas = np.empty(STATE_SIZE)
    fields = np.empty(ODOMETRY_FIELDS)
    refs = np.empty(REF_SIZE)
    truth = np.empty(12)
    dt = dt_us * 1e-6
    for k in range(k_begin, k_end):
        t = (k * dt_us) * 1e-6
        measure(x, fields, meas)
        evaluate_references(ref_table, t, refs)
        run_step(meas, refs, gains, state, dt, k == 0, cmd, out, work)
        if logging or scoring:
            step_and_truth_into(x, cmd, t, dt, draws[k], plant, x_next, truth)
        else:
            step_into(x, cmd, t, dt, draws[k], plant, x_next)
        if logging:
            log_meas[k, :] = meas
            log_out[k, :] = out
            log_truth[k, :] = truth
            log_cmd[k, :] = cmd
        if scoring:
            online_metrics.record(k, meas, out, truth, cmd, acc, err, hodo)
        x[:] = x_next
        if lost(x):
            return k + 1
    return k_end


@dataclass
class RunLog:
    """Per-step arrays of a run, float32 like the wire (t in s, float64)."""

    t: np.ndarray
    meas: np.ndarray  # (N, 12) measured state, layout of simulator.dynamics
    out: np.ndarray  # (N, OUT_SIZE) controller internals, layout of autopilot.controller
    truth: np.ndarray  # (N, 12) d1, d2, Delta f_V, Delta f_mu
    cmd: np.ndarray  # (N, 4) applied command
    lost: bool
    dt: float


def run(scenario, duration: float | None = None, seed: int | None = None, gains=None, progress=None) -> RunLog:
    """Fly ``scenario`` in this process and return its log; ``progress(t_sim)`` is called per chunk."""
    duration = scenario.duration if duration is None else duration
    seed = scenario.seed if seed is None else seed
    n = int(round(duration / scenario.dt))
    logs = (np.zeros((n, STATE_SIZE), np.float32), np.zeros((n, OUT_SIZE), np.float32),
            np.zeros((n, 12), np.float32), np.zeros((n, 4), np.float32))  # fmt: skip
    x = scenario.x0.copy()
    ctrl = new_buffers()
    draws = noise(seed, n)
    table = scenario.reference_table()
    chunk = max(1, int(round(CHUNK_S / scenario.dt)))
    done = 0
    while done < n:
        end = min(n, done + chunk)
        reached = closed_loop(done, end, x, ctrl, scenario.dt_us, table, gains or scenario.gains, scenario.plant,
                              draws, *logs, NO_SCORES)  # fmt: skip
        if progress is not None:
            progress(reached * scenario.dt)
        if reached < end:
            done = reached
            break
        done = end
    t = (np.arange(done, dtype=np.int64) * scenario.dt_us) * 1e-6
    return RunLog(t, *(a[:done] for a in logs), lost=done < n, dt=scenario.dt)
