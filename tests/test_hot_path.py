"""The per-frame path of the lockstep pair allocates nothing that stays: the autopilot's ``on_state_values``
(the control step, the answer, the log's packing, telemetry) run for many frames under tracemalloc, on a bus
whose outputs are dropped (what is measured is the process's own memory, not a fake's record of it); and the
simulator's frames (the state out, the answer in, the plant's steps, the log's packing, the clock) on a line
that answers at once."""

import gc
import tracemalloc

from fakes import AnsweringSimBus, DroppingBus, hover_controls, hover_fields

from autopilot import process as ap_mod
from helisitl.core import scenario as scenario_mod
from helisitl.protocol.constants import TRAJECTORY
from simulator import vehicle as sim_mod

WARM = 3000  # frames before the measurement: the caches settle meanwhile (~50 KiB, traced)
FRAMES = 3000  # 12 s of simulated time at 250 Hz: every telemetry stream goes out many times
KEPT_MAX = 32 * 1024  # bytes kept over FRAMES frames at most: one object kept a frame would be ~280 KiB


def flying_autopilot():
    sc = scenario_mod.parse_file("paper")
    pilot = ap_mod.Autopilot(sc, DroppingBus())
    pilot.armed, pilot.mode = True, TRAJECTORY
    return pilot, hover_fields(sc), pilot.ctrl_period_us


def test_the_autopilot_answers_every_state_and_keeps_no_memory_per_frame():
    pilot, fields, period = flying_autopilot()
    tracemalloc.start()  # before the warm-up: an object made then and replaced later is no growth
    try:
        for k in range(WARM):
            pilot.on_state_values(k * period, fields)
        gc.collect()
        before, _ = tracemalloc.get_traced_memory()
        tracemalloc.reset_peak()
        for k in range(WARM, WARM + FRAMES):
            pilot.on_state_values(k * period, fields)
        gc.collect()
        after, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert pilot.last_answer_us == (WARM + FRAMES - 1) * period and pilot.steps == WARM + FRAMES  # each answered
    assert pilot.control.started and not pilot.ctrl_fault  # the law flew every frame (nothing held)
    assert after - before < KEPT_MAX, f"{after - before} bytes kept over {FRAMES} frames"
    assert peak - before < 64 * 1024, f"a frame's transient allocations peaked at {peak - before} bytes"


def test_the_simulator_steps_every_frame_and_keeps_no_memory_per_frame():
    sc = scenario_mod.parse_file("paper")
    controls = hover_controls(sc)
    # within the first block of noise rows (a new block, ~200 KiB, is drawn every NOISE_BLOCK plant steps and kept
    # until the next), ~4 s of simulated time (the open-loop hover of the answering line drifts away after ~10 s)
    frames = sim_mod.NOISE_BLOCK // sc.control_every - 1
    duration = frames * sc.control_every * sc.dt
    sim_mod.Simulator(sc, 1, AnsweringSimBus(controls)).run(duration)  # the caches and the compiled code settle
    sim = sim_mod.Simulator(sc, 1, AnsweringSimBus(controls))
    gc.collect()
    tracemalloc.start()
    try:
        before, _ = tracemalloc.get_traced_memory()
        counters = sim.run(duration)
        gc.collect()
        after, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert counters["frames"] == frames and counters["steps"] == frames * sc.control_every  # each stepped once
    assert counters["resends"] == counters["stale"] == counters["held"] == counters["bad_commands"] == 0
    # one object kept a frame would be ~56 KiB over the run; what a run keeps once (its rate meter) is far below
    assert after - before < KEPT_MAX, f"{after - before} bytes kept over {frames} frames"
    assert peak - before < 64 * 1024, f"a frame's transient allocations peaked at {peak - before} bytes"
