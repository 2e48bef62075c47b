"""``heli-sim``: the simulator process, a thin shell around ``simulator.dynamics``.

Lockstep (ARCHITECTURE.md): publish the state of step k as ODOMETRY stamped
``time_usec = k*dt`` (plus HELI_SIM_TRUTH for the observer metrics), wait for the
HIL_ACTUATOR_CONTROLS that echoes that stamp, apply it, step. A timeout re-sends the state
(counted); ``--max-silent`` timeouts in a row stop the simulator with a clear message.
Noise rows come from ``default_rng(seed)`` in blocks, the same stream as the in-process run.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from helisitl import bus as busmod
from helisitl import scenario as scenario_mod
from helisitl.wire_state import ODOMETRY_FIELDS, denormalise_command, round_float32, state_to_odometry

from .dynamics import STATE_SIZE, step_into, truth_into

SIM_COMPID = 220  # a component id of its own; the autopilot is component 1
NOISE_BLOCK = 4096
MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_FRD = 1, 12


class NoiseStream:
    """Rows of ``default_rng(seed).standard_normal((n, 6))``, drawn a block at a time."""

    def __init__(self, seed: int):
        self.rng = np.random.default_rng(seed)
        self.block = self.rng.standard_normal((NOISE_BLOCK, 6))
        self.i = 0

    def next(self) -> np.ndarray:
        if self.i == NOISE_BLOCK:
            self.block, self.i = self.rng.standard_normal((NOISE_BLOCK, 6)), 0
        self.i += 1
        return self.block[self.i - 1]


def odometry(mav, time_usec: int, f: np.ndarray):
    nan_cov = [float("nan")] + [0.0] * 20
    return mav.odometry_encode(time_usec, MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_FRD, f[0], f[1], f[2],
                               [f[3], f[4], f[5], f[6]], f[7], f[8], f[9], f[10], f[11], f[12],
                               nan_cov, nan_cov, 0, 0, 100)  # fmt: skip


class SilentAutopilot(RuntimeError):
    pass


def run(sc, duration: float, seed: int, bus, resend_s: float = 0.5, max_silent: int = 10) -> dict:
    """The lockstep loop; returns counters. Raises SilentAutopilot after max_silent timeouts."""
    controls_sub = bus.subscribe("HIL_ACTUATOR_CONTROLS")
    x = sc.x0.copy()
    x_next = np.empty(STATE_SIZE)
    fields = np.empty(ODOMETRY_FIELDS)
    truth = np.empty(12)
    cmd = np.empty(4)
    noise = NoiseStream(seed)
    g = sc.gains
    n = int(round(duration / sc.dt))
    resends = stale = 0
    for k in range(n):
        t_us = k * sc.dt_us
        t = t_us * 1e-6
        state_to_odometry(x, fields)
        round_float32(fields)
        bus.publish(odometry(bus.mav, t_us, fields))
        silent = 0
        while True:
            msg = controls_sub.recv(timeout=resend_s)
            if msg is None:
                silent += 1
                if silent >= max_silent:
                    raise SilentAutopilot(f"no actuator command for t = {t:.3f} s after {silent} re-sends "
                                          f"of {resend_s} s: is heli-autopilot running on run id {bus.run_id!r}?")
                resends += 1
                bus.publish(odometry(bus.mav, t_us, fields))
                continue
            if msg.time_usec == t_us:
                break
            stale += 1  # an answer to an earlier (re-sent) state
        denormalise_command(np.asarray(msg.controls[:4], float), g.thrust_fullscale, g.torque_fullscale, cmd)
        truth_into(x, cmd, t, sc.plant, truth)
        bus.publish(bus.mav.heli_sim_truth_encode(t_us, truth[0:3], truth[3:6], truth[6:9], truth[9:12]))
        step_into(x, cmd, t, sc.dt, noise.next(), sc.plant, x_next)
        x[:] = x_next
    return {"steps": n, "resends": resends, "stale": stale}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="heli-sim", description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--duration", type=float)
    ap.add_argument("--seed", type=int)
    ap.add_argument("--sysid", type=int, default=1)
    ap.add_argument("--resend", type=float, default=0.5, help="wall seconds before the state is re-sent")
    ap.add_argument("--max-silent", type=int, default=10, help="re-sends in a row before giving up")
    busmod.add_bus_arguments(ap)
    a = ap.parse_args(argv)
    try:
        sc = scenario_mod.load(a.scenario)
    except scenario_mod.ScenarioError as exc:
        print(f"heli-sim: {exc}", file=sys.stderr)
        return 2
    duration = sc.duration if a.duration is None else a.duration
    seed = sc.seed if a.seed is None else a.seed
    with busmod.Bus(a.run_id, sysid=a.sysid, compid=SIM_COMPID, name="sim", config=busmod.config_from_args(a)) as bus:
        try:
            counters = run(sc, duration, seed, bus, a.resend, a.max_silent)
        except SilentAutopilot as exc:
            print(f"heli-sim: stopped: {exc}", file=sys.stderr)
            return 3
        except KeyboardInterrupt:
            return 130
    print(f"heli-sim: {counters['steps']} steps, {counters['resends']} re-sends, {counters['stale']} stale answers")
    return 0


if __name__ == "__main__":
    sys.exit(main())
