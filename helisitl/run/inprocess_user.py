"""The in-process closed loop of :mod:`helisitl.run.inprocess` (which calls :func:`fly`) with a user's
controller (:mod:`autopilot.api`).

The same plant steps, references, wire rounding and frame rows as the shipped controllers' loop, and the
same handling as heli-autopilot's (:class:`autopilot.plugins.PluginLaw`): a faulty frame holds the last
command and restarts the controller at the next one, so a run here and as separate processes agree.

- the compiled form runs inside :func:`closed_loop_compiled`, one compiled call per chunk, specialised for
  its ``step`` (:func:`specialised_loop`); a non-finite or beyond-float32 output is its fault here
  (inside compiled code nothing can raise and be caught, and wall time is not measured);
- the plain form is called from a Python loop over the frames, guarded by the law (every fault kind).
"""

from __future__ import annotations

import hashlib
import importlib.util
import inspect
import sys
import tempfile
import textwrap
from pathlib import Path

import numpy as np

from autopilot.laws.controller import OUT_SIZE, REF_SIZE
from autopilot.laws.plugin_step import API_REFS_SIZE, actuate, api_refs, fill_out, out_of_range
from autopilot.plugins import COMPILED
from helisitl.core.jit import JIT_ENABLED, njit
from helisitl.core.signal_eval import evaluate_references
from helisitl.core.wire_state import ODOMETRY_FIELDS, measure
from simulator.dynamics import STATE_SIZE, lost, step_and_truth_into, step_into


@njit
def closed_loop_compiled(k_begin, k_end, x, step, params, vehicle, state, signals, limits, spa_h, started,
                         faults, dt_us, every, ref_table, plant, draws, log_meas, log_out, log_truth, log_cmd,
                         log_signals):  # fmt: skip
    """Plant steps k_begin..k_end-1 with the compiled user ``step`` every ``every`` steps; ``started`` (1)
    and ``faults`` (1) carry over between chunks; returns the plant step index reached."""
    x_next = np.empty(STATE_SIZE)
    meas = np.empty(STATE_SIZE)
    fields = np.empty(ODOMETRY_FIELDS)
    refs = np.empty(REF_SIZE)
    api = np.empty(API_REFS_SIZE)
    truth = np.empty(12)
    raw = np.zeros(4)
    cmd = np.zeros(4)
    controls = np.zeros(4)
    out = np.zeros(OUT_SIZE)
    if k_begin > 0:  # the held command and last buffer of the previous chunk
        cmd[:] = log_cmd[(k_begin - 1) // every]
        out[:] = log_out[(k_begin - 1) // every]
    dt = dt_us * 1e-6
    ctrl_dt = (every * dt_us) * 1e-6
    for k in range(k_begin, k_end):
        t = (k * dt_us) * 1e-6
        if k % every == 0:
            j = k // every
            measure(x, fields, meas)
            evaluate_references(ref_table, t, refs)
            api_refs(refs, spa_h, api)
            initialise = started[0] == 0
            if initialise:
                state[:] = 0.0
            raw[:] = 0.0
            step(t, ctrl_dt, meas, api, vehicle, params, state, initialise, raw, signals)
            if out_of_range(raw):  # hold the last command, restart at the next frame
                faults[0] += 1
                started[0] = 0
            else:
                actuate(raw, limits[0], limits[1], limits[2], limits[3], cmd, controls)
                fill_out(refs, api, cmd, out)
                started[0] = 1
            step_and_truth_into(x, cmd, t, dt, draws[k], plant, x_next, truth)
            log_meas[j, :] = meas
            log_out[j, :] = out
            log_truth[j, :] = truth
            log_cmd[j, :] = cmd
            log_signals[j, :] = signals
        else:
            step_into(x, cmd, t, dt, draws[k], plant, x_next)
        x[:] = x_next
        if lost(x):
            return k + 1
    return k_end


LOOPS_DIR = Path(tempfile.gettempdir()) / "heli-sitl-user-loops"  # outside the source tree: generated
_LOOPS: dict = {}


def specialised_loop(step):
    """:func:`closed_loop_compiled` with ``step`` bound as a global of a generated module file.

    Why: a compiled function that takes another as an argument is typed by that dispatcher's identity,
    which is new in every process, so numba's disk cache never hits and each process (a Monte Carlo
    worker) compiled the loop again (~30 s). A loop in a file of its own, named by a digest of the
    user's module source, is cached like the shipped loop; an edited law gets a new file. Without the
    compiler, or where the file cannot be written, the loop takes ``step`` as an argument."""
    if not JIT_ENABLED:
        return lambda *args: closed_loop_compiled(args[0], args[1], args[2], step, *args[3:])
    if step in _LOOPS:
        return _LOOPS[step]
    py = step.py_func
    digest = hashlib.sha1(Path(inspect.getfile(py)).read_bytes() + f"{py.__module__}:{py.__qualname__}".encode())
    body = textwrap.dedent(inspect.getsource(closed_loop_compiled)).replace("x, step, params", "x, params", 1)
    source = "from helisitl.run.inprocess_user import *  # noqa: F403\n\nstep = None\n\n\n" + body
    path = LOOPS_DIR / f"loop_{digest.hexdigest()[:20]}.py"
    try:
        LOOPS_DIR.mkdir(parents=True, exist_ok=True)
        if not path.exists() or path.read_text() != source:
            path.write_text(source)
    except OSError:
        return lambda *args: closed_loop_compiled(args[0], args[1], args[2], step, *args[3:])
    spec = importlib.util.spec_from_file_location(f"helisitl_user_loop_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # the cache's environment is rebuilt by importing it by name
    spec.loader.exec_module(module)
    module.step = step  # resolved when the loop compiles (or loads from the cache)
    _LOOPS[step] = module.closed_loop_compiled
    return _LOOPS[step]


def _plain_loop(k_begin, k_end, x, law, gains, state, dt_us, every, table, plant, draws, logs, log_signals):
    log_meas, log_out, log_truth, log_cmd = logs
    x_next, meas, fields = np.empty(STATE_SIZE), np.empty(STATE_SIZE), np.empty(ODOMETRY_FIELDS)
    refs, truth = np.empty(REF_SIZE), np.empty(12)
    dt, ctrl_dt = dt_us * 1e-6, (every * dt_us) * 1e-6
    cmd = state["cmd"]
    for k in range(k_begin, k_end):
        t = (k * dt_us) * 1e-6
        if k % every == 0:
            j = k // every
            measure(x, fields, meas)
            evaluate_references(table, t, refs)
            fault = law.step(t, meas, refs, ctrl_dt, not state["started"], gains)
            state["started"] = fault is None
            if fault is None:
                cmd[:] = law.cmd
            step_and_truth_into(x, cmd, t, dt, draws[k], plant, x_next, truth)
            log_meas[j, :], log_out[j, :], log_truth[j, :], log_cmd[j, :] = meas, law.out, truth, cmd
            log_signals[j, :] = law.signal_values
        else:
            step_into(x, cmd, t, dt, draws[k], plant, x_next)
        x[:] = x_next
        if lost(x):
            return k + 1
    return k_end


def fly(scenario, law, gains, draws, n: int, chunk: int, progress=None):
    """The ``n`` plant steps of :func:`helisitl.run.inprocess.run` with the user's controller ``law``
    (autopilot.plugins.PluginLaw), ``chunk`` steps per call: (steps done, the four log arrays, the published
    signals by name, the faults by kind), one row per control frame flown."""
    every = scenario.control_every
    frames = -(-n // every)
    logs = (np.zeros((frames, STATE_SIZE), np.float32), np.zeros((frames, OUT_SIZE), np.float32),
            np.zeros((frames, 12), np.float32), np.zeros((frames, 4), np.float32))  # fmt: skip
    n_signals = len(law.reg.signals)
    log_signals = np.zeros((frames, n_signals), np.float32)
    x = scenario.x0.copy()
    table = scenario.reference_table()
    compiled = law.reg.form == COMPILED
    started, faults = np.zeros(1, np.int64), np.zeros(1, np.int64)
    limits = np.array([gains.thrust_max, gains.torque_max, gains.thrust_fullscale, gains.torque_fullscale])
    plain_state = {"started": False, "cmd": np.zeros(4)}
    loop = specialised_loop(law.reg.target.step) if compiled else None
    done = 0
    while done < n:
        end = min(n, done + chunk)
        if compiled:
            reached = loop(done, end, x, law.param_array, law.vehicle_array,
                                           law.state, law.signal_values, limits, float(gains.spa_h_pos), started,
                                           faults, scenario.dt_us, every, table, scenario.plant, draws, *logs,
                                           log_signals)  # fmt: skip
        else:
            reached = _plain_loop(done, end, x, law, gains, plain_state, scenario.dt_us, every, table,
                                  scenario.plant, draws, logs, log_signals)  # fmt: skip
        if progress is not None:
            progress(reached * scenario.dt)
        if reached < end:
            done = reached
            break
        done = end
    rows = -(-done // every)
    counted = dict(law.faults) if not compiled else ({"not finite": int(faults[0])} if faults[0] else {})
    signals = {s: log_signals[:rows, i] for i, s in enumerate(law.reg.signals)}
    return done, tuple(a[:rows] for a in logs), signals, counted
