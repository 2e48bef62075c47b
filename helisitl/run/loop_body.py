"""The in-process loop body every controller flies in (:func:`frame_loop`), and the shipped controllers' frame.

:func:`frame_loop`'s per-frame call is this module's global ``control``: :func:`shipped_control` (the compiled
step of :mod:`autopilot.laws.controller`) here, for :func:`helisitl.run.inprocess.closed_loop`; a user's frame
where :mod:`helisitl.run.inprocess_user` binds its own (one body, so a user's run and a shipped one take the
same plant steps, references, wire rounding and log rows).
"""

import numpy as np

from autopilot.laws.controller import REF_SIZE, run_step
from helisitl.analysis import online_metrics
from helisitl.core.jit import njit
from helisitl.core.signal_eval import evaluate_references
from helisitl.core.wire_state import ODOMETRY_FIELDS, measure
from simulator.dynamics import STATE_SIZE, lost, step_and_truth_into, step_into

NO_SCORES = (np.zeros(0), np.zeros((0, online_metrics.SCRATCH_WIDTH)), np.zeros((0, online_metrics.SCRATCH_WIDTH)))


@njit
def frame_loop(k_begin, k_end, x, ctrl, cmd, out, signals, dt_us, every, ref_table, plant, draws, log_meas, log_out,
               log_truth, log_cmd, log_signals, scores):  # fmt: skip
    """The loop body every controller flies in: plant steps k_begin..k_end-1 from plant state ``x`` (updated
    in place), the module global ``control`` every ``every`` steps (``control(t, dt, meas, refs, k == 0, ctrl,
    cmd, out, signals)`` fills the command as the plant applies it, the log buffer and the published signals;
    ``ctrl``: what it needs besides, its own); fills the log rows (one per control frame) and returns the plant
    step index reached. ``cmd``, ``out`` and ``signals`` are the caller's: they carry over between chunks.

    Here ``control`` is :func:`shipped_control`; :mod:`helisitl.run.inprocess_user` flies a user's controller
    in this very body with its own ``control`` bound (a generated module for the compiled form, the same code
    object with other globals for the plain one).

    Either log or score: empty log arrays (0 rows) skip the log; ``scores`` = (acc, err, hodo) of
    :mod:`helisitl.analysis.online_metrics` (empty arrays: no scoring) gathers the metrics instead, at
    the same frame rows the log would hold; ``log_signals`` (frames, len(signals)) the signals' rows."""
    logging = log_meas.shape[0] > 0
    acc, err, hodo = scores
    scoring = acc.shape[0] > 0
    x_next = np.empty(STATE_SIZE)
    meas = np.empty(STATE_SIZE)
    fields = np.empty(ODOMETRY_FIELDS)
    refs = np.empty(REF_SIZE)
    truth = np.empty(12)
    dt = dt_us * 1e-6
    ctrl_dt = (every * dt_us) * 1e-6  # as heli-autopilot computes it from the stamps
    for k in range(k_begin, k_end):
        t = (k * dt_us) * 1e-6
        if k % every == 0:
            j = k // every
            measure(x, fields, meas)
            evaluate_references(ref_table, t, refs)
            control(t, ctrl_dt, meas, refs, k == 0, ctrl, cmd, out, signals)
            if logging or scoring:
                step_and_truth_into(x, cmd, t, dt, draws[k], plant, x_next, truth)
            else:
                step_into(x, cmd, t, dt, draws[k], plant, x_next)
            if logging:
                log_meas[j, :] = meas
                log_out[j, :] = out
                log_truth[j, :] = truth
                log_cmd[j, :] = cmd
                if log_signals.shape[1] > 0:
                    log_signals[j, :] = signals
            if scoring:
                online_metrics.record(j, meas, out, truth, cmd, acc, err, hodo)
        else:
            step_into(x, cmd, t, dt, draws[k], plant, x_next)
        x[:] = x_next
        if lost(x):
            return k + 1
    return k_end


@njit
def shipped_control(t, dt, meas, refs, initialise, ctrl, cmd, out, signals):
    """A shipped controller's frame: the compiled step of :mod:`autopilot.laws.controller`; ``ctrl`` =
    (gains, state, work)."""
    gains, state, work = ctrl
    run_step(meas, refs, gains, state, dt, initialise, cmd, out, work)


control = shipped_control  # frame_loop's frame, resolved when it compiles
