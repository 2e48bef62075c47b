"""The lockstep frame loop, the one that steps every simulator run: N vehicles on one simulated clock.

``heli-sim`` flies a world of one (:meth:`simulator.vehicle.Simulator.run`), ``heli-sim --vehicles N`` a world of
N (:mod:`simulator.world`); both through :func:`fly`. At each control frame: every vehicle's housekeeping
(SYSTEM_TIME, HEARTBEAT; the real-time factor on each new second), all N states out, then all N answers in
(each applied as it comes; a withheld state has nothing to answer and the last command is held), then all N
plants advanced through their own noise; then the pacing (``--speed``: the frame ending at simulated time
t_end is not done before t_end / speed) and the progress callback. So no vehicle runs ahead of another, each
sees the states, commands and noise rows of its solo run, and one vehicle's loop is the world's with N = 1.

The vehicle's side of each step is :class:`simulator.vehicle.Simulator`'s per-frame API (``housekeeping``,
``send_state``, ``take_answer``, ``advance``, ``publish_rates``, ``summarise``, ``flush``); the loop holds what
is the world's: the clock, the pacing, the rates and the summary.
"""

from __future__ import annotations

import time

from helisitl.transport import bus as busmod

from .pacing import Pacer, RateMeter


class SilentAutopilot(RuntimeError):
    """An autopilot stopped answering (or closed its line): simulated time stood still, then the run ended."""


class VehicleLost(RuntimeError):
    """The state left the simulated world (non-finite or more than 1 km out): the run ends here. ``sysid``:
    the vehicle's."""

    def __init__(self, message: str, sysid: int | None = None):
        super().__init__(message)
        self.sysid = sysid


def fly(sims: list, duration: float, speed: float | None = None, progress=None) -> tuple[dict, dict]:
    """Fly ``sims`` (one scenario's rates) for ``duration`` simulated seconds: (counters by system id, the
    world's summary). The vehicles' last log batches go out however the run ends."""
    try:
        return _fly(sims, duration, speed, progress)
    finally:
        for sim in sims:
            sim.flush()


def _closed(sims: list, sim, t_us: int) -> SilentAutopilot:
    """The autopilot closed its local line: the error, naming the vehicle in a world of several."""
    closed = sim.closed_error(t_us)
    return SilentAutopilot(f"vehicle {sim.bus.sysid}: {closed}") if len(sims) > 1 else closed


def _fly(sims: list, duration: float, speed: float | None, progress) -> tuple[dict, dict]:
    sc = sims[0].sc
    n, every, dt_us = int(round(duration / sc.dt)), sc.control_every, sc.dt_us
    for sim in sims:
        sim.begin()
    wall0, cpu0 = time.monotonic(), time.thread_time()
    rates = RateMeter(wall0)
    pacer = None if speed is None else Pacer(speed, wall0)
    frames = 0
    for k0 in range(0, n, every):
        t_us = k0 * dt_us
        second = [sim.housekeeping(t_us) for sim in sims]  # (every vehicle's clock is the world's)
        if second[0] and k0 > 0:
            _report(sims, rates, t_us)
        sent = []
        for sim in sims:  # all N states first ...
            try:
                sent.append(sim.send_state(t_us))
            except busmod.LineClosed:
                raise _closed(sims, sim, t_us) from None
        for sim, at in zip(sims, sent, strict=True):  # ... then all N answers
            try:
                sim.take_answer(t_us, at)
            except busmod.LineClosed:
                raise _closed(sims, sim, t_us) from None
        k_end = min(n, k0 + every)
        for sim in sims:  # ... then all N plants, each through its own noise
            sim.advance(k0, k_end, t_us)
        frames += 1
        if pacer is not None:
            sleep_s = pacer.sleep_s(k_end * dt_us * 1e-6, time.monotonic())
            if sleep_s > 0:
                time.sleep(sleep_s)
        if progress is not None and k0 % 1000 < every:
            progress(t_us * 1e-6)
    wall, cpu_s = time.monotonic() - wall0, time.thread_time() - cpu0
    out = {sim.bus.sysid: sim.summarise(wall, cpu_s) for sim in sims}
    steps = sims[0].counters["steps"]
    _report(sims, rates, steps * dt_us)
    sim_s = steps * dt_us * 1e-6
    summary = {"vehicles": len(sims), "frames": frames, "wall_s": round(wall, 3),
               "rtf": round(sim_s / max(wall, 1e-9), 3),
               "vehicle_s_per_wall_s": round(len(sims) * sim_s / max(wall, 1e-9), 3),
               "cpu_us_per_frame": round(1e6 * cpu_s / max(frames, 1), 1)}  # fmt: skip
    return out, summary


def _report(sims: list, rates: RateMeter, t_us: int) -> None:
    """The world's real-time factor (live and since the start) on every vehicle's key."""
    live, run = rates.update(t_us, time.monotonic())
    for sim in sims:
        sim.publish_rates(t_us, live, run)
