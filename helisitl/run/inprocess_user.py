"""The in-process closed loop of :mod:`helisitl.run.inprocess` (which calls :func:`fly`) with a user's
controller (:mod:`autopilot.api`).

One loop body for every controller: :func:`helisitl.run.loop_body.frame_loop`, whose per-frame call is its
module global ``control``; here it is bound to a user's frame. The same plant steps, references, wire
rounding and frame rows as the shipped controllers' loop, and the same handling as heli-autopilot's
(:class:`autopilot.plugins.PluginLaw`): a faulty frame holds the last command and restarts the controller
at the next one, so a run here and as separate processes agree.

- the compiled form: :func:`compiled_control` around its ``step``, inside ``frame_loop``, one compiled call
  per chunk, specialised for that ``step`` (:func:`specialised_loop`); a non-finite or beyond-float32 output
  is its fault here (inside compiled code nothing can raise and be caught, and wall time is not measured);
- the plain form: :func:`plain_control` calls the guarded law (every fault kind) from ``frame_loop``'s own
  code run as Python (the same code object with other globals, :func:`_with_control`).
"""

from __future__ import annotations

import hashlib
import importlib.util
import inspect
import sys
import tempfile
import textwrap
import types
from pathlib import Path

import numpy as np

from autopilot.laws.controller import OUT_SIZE
from autopilot.laws.plugin_step import API_REFS_SIZE, actuate, api_refs, fill_out, out_of_range
from autopilot.plugins import COMPILED
from helisitl.core.jit import JIT_ENABLED, njit
from simulator.dynamics import STATE_SIZE

from .loop_body import NO_SCORES, frame_loop

step = None  # the user's compiled step: bound in each generated loop module (specialised_loop)


@njit
def compiled_control(t, dt, meas, refs, initialise, ctrl, cmd, out, signals):
    """A compiled user's frame (``step``: the module global). ``ctrl`` = (params, vehicle, state, limits, spa_h,
    started, faults, api, raw, controls); ``started`` (1) and ``faults`` (1) carry over between chunks."""
    params, vehicle, state, limits, spa_h, started, faults, api, raw, controls = ctrl
    api_refs(refs, spa_h, api)
    first = started[0] == 0
    if first:
        state[:] = 0.0
    raw[:] = 0.0
    step(t, dt, meas, api, vehicle, params, state, first, raw, signals)
    if out_of_range(raw):  # hold the last command, restart at the next frame
        faults[0] += 1
        started[0] = 0
    else:
        actuate(raw, limits[0], limits[1], limits[2], limits[3], cmd, controls)
        fill_out(refs, api, cmd, out)
        started[0] = 1


def plain_control(t, dt, meas, refs, initialise, ctrl, cmd, out, signals):
    """A plain user's frame through its guarded law; ``ctrl`` = (law, gains, started)."""
    law, gains, started = ctrl
    fault = law.step(t, meas, refs, dt, started[0] == 0, gains)
    started[0] = fault is None
    if fault is None:
        cmd[:] = law.cmd
    out[:] = law.out
    signals[:] = law.signal_values


def _with_control(control, **extra):
    """``frame_loop``'s code as plain Python with ``control`` (and ``extra`` globals) bound instead."""
    py = getattr(frame_loop, "py_func", frame_loop)
    return types.FunctionType(py.__code__, {**py.__globals__, "control": control, **extra}, py.__name__)


LOOPS_DIR = Path(tempfile.gettempdir()) / "heli-sitl-user-loops"  # outside the source tree: generated
_LOOPS: dict = {}


def specialised_loop(user_step):
    """``frame_loop`` flying :func:`compiled_control` with ``user_step`` bound as ``step``, compiled from a
    generated module file.

    Why: a compiled function that takes another as an argument is typed by that dispatcher's identity,
    which is new in every process, so numba's disk cache never hits and each process (a Monte Carlo
    worker) compiled the loop again (~30 s). A loop in a file of its own, named by a digest of the
    user's module source, is cached like the shipped loop; an edited law gets a new file. Without the
    compiler, or where the file cannot be written, the same code runs as Python."""
    plain = getattr(compiled_control, "py_func", compiled_control)
    fallback = _with_control(types.FunctionType(plain.__code__, {**plain.__globals__, "step": user_step}))
    if not JIT_ENABLED:
        return fallback
    if user_step in _LOOPS:
        return _LOOPS[user_step]
    py = user_step.py_func
    digest = hashlib.sha1(Path(inspect.getfile(py)).read_bytes() + f"{py.__module__}:{py.__qualname__}".encode())
    bodies = [textwrap.dedent(inspect.getsource(f)) for f in (compiled_control, frame_loop)]
    head = "".join(f"from helisitl.run.{m} import *  # noqa: F403\n" for m in ("loop_body", "inprocess_user"))
    source = head + "\nstep = None\n\n\n" + "\n\n".join(bodies) + "\n\ncontrol = compiled_control\n"
    path = LOOPS_DIR / f"loop_{digest.hexdigest()[:20]}.py"
    try:
        LOOPS_DIR.mkdir(parents=True, exist_ok=True)
        if not path.exists() or path.read_text() != source:
            path.write_text(source)
    except OSError:
        return fallback
    spec = importlib.util.spec_from_file_location(f"helisitl_user_loop_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # the cache's environment is rebuilt by importing it by name
    spec.loader.exec_module(module)
    module.step = user_step  # resolved when the loop compiles (or loads from the cache)
    _LOOPS[user_step] = module.frame_loop
    return _LOOPS[user_step]


def fly(scenario, law, gains, draws, n: int, chunk: int, progress=None):
    """The ``n`` plant steps of :func:`helisitl.run.inprocess.run` with the user's controller ``law``
    (autopilot.plugins.PluginLaw), ``chunk`` steps per call: (steps done, the four log arrays, the published
    signals by name, the faults by kind), one row per control frame flown."""
    every = scenario.control_every
    frames = -(-n // every)
    logs = (np.zeros((frames, STATE_SIZE), np.float32), np.zeros((frames, OUT_SIZE), np.float32),
            np.zeros((frames, 12), np.float32), np.zeros((frames, 4), np.float32))  # fmt: skip
    log_signals = np.zeros((frames, len(law.reg.signals)), np.float32)
    x = scenario.x0.copy()
    table = scenario.reference_table()
    started, faults = np.zeros(1, np.int64), np.zeros(1, np.int64)
    cmd, out = np.zeros(4), np.zeros(OUT_SIZE)
    if law.reg.form == COMPILED:
        limits = np.array([gains.thrust_max, gains.torque_max, gains.thrust_fullscale, gains.torque_fullscale])
        loop = specialised_loop(law.reg.target.step)
        ctrl = (law.param_array, law.vehicle_array, law.state, limits, float(gains.spa_h_pos), started, faults,
                np.empty(API_REFS_SIZE), np.zeros(4), np.zeros(4))  # fmt: skip
    else:
        loop, ctrl = _with_control(plain_control), (law, gains, started)
    done = 0
    while done < n:
        end = min(n, done + chunk)
        reached = loop(done, end, x, ctrl, cmd, out, law.signal_values, scenario.dt_us, every, table, scenario.plant,
                       draws, *logs, log_signals, NO_SCORES)  # fmt: skip
        if progress is not None:
            progress(reached * scenario.dt)
        if reached < end:
            done = reached
            break
        done = end
    rows = -(-done // every)
    counted = dict(law.faults) if law.reg.form != COMPILED else ({"not finite": int(faults[0])} if faults[0] else {})
    signals = {s: log_signals[:rows, i] for i, s in enumerate(law.reg.signals)}
    return done, tuple(a[:rows] for a in logs), signals, counted
