"""``heli-sim``: the simulator process, a thin shell around ``simulator.dynamics``.

Lockstep (ARCHITECTURE.md), always: at each control frame (plant steps k with k % N == 0, N =
the scenario's ``[run] control_rate_hz`` in plant steps) publish the state as ODOMETRY stamped
``time_usec = k*dt``, wait for the HIL_ACTUATOR_CONTROLS that echoes that stamp, publish
HELI_SIM_TRUTH at (state, command), then take N plant steps holding that command. The state goes
to the autopilot alone, on the private lockstep line (:func:`helisitl.transport.bus.lockstep_key`);
ODOMETRY and HELI_SIM_TRUTH go to the run's ``mav/`` keys in batches of up to ``BATCH_SPAN_US``
(100 ms) of simulated time (:class:`helisitl.transport.bus.FrameBatcher`), for the recorder and
anyone else.

The line (:mod:`helisitl.transport.local_line`): with ``--line auto`` (the default) the lockstep frames go
over a local socket when the autopilot announces one on this host, else over zenoh; ``--line local`` makes
the local one a requirement, ``--line zenoh`` never uses it. The line used is in the summary (``local line``
or ``zenoh line``) and goes out once per simulated second as NAMED_VALUE_INT ``line_local`` (1 or 0). An
autopilot that closes the local line (it exited or died) stops the simulator at once, as its silence would.

Lost samples (the requesting end of the lockstep, :class:`helisitl.transport.lockstep.LockstepRequester`):
a wall-clock timeout re-sends the state (counted), first after ``RESEND_FIRST_S`` (a lost sample costs a
few ms, not the whole ``--resend``), doubling up to ``--resend``; an answer to an older state is dropped
as stale. A silence of ``--resend`` is said (stderr and the run's log: which line, through which endpoints, so a
link down between two hosts reads as such) and so is the answer that ends it: simulated time stands still
meanwhile, and the flight resumes where it stopped. ``--max-silent`` times ``--resend`` of silence stops the
simulator with a clear message naming the line and exit status 3.

Real time (``--speed X``, :mod:`simulator.pacing`) is the same lockstep, paced by the wall clock: a
frame that ends at simulated time t is not finished before wall time t/X; ``--speed`` only caps the rate.
When the stack cannot keep up, simulated time runs slower: the achieved real-time factor goes out once
per simulated second as NAMED_VALUE_FLOAT ``rtf`` (over the last wall second or so; ``rtf_run`` is the
average since the start), and into the summary. A pacer that fell behind does not race to catch up (at
most ``CATCH_UP_S`` of wall time).

Fault injection: ``--deadline MS`` holds the last command for a frame whose answer has not been
seen within MS wall milliseconds of the state (the free-running behaviour; such frames are counted as
``held``, the late answer is dropped as stale). ``--drop-state T0:T1`` withholds ODOMETRY between those
simulated times and sends SYSTEM_TIME every frame instead, so the autopilot's state-loss failsafe
can be exercised; meanwhile the plant holds the last command (nothing to wait for).

HEARTBEAT and SYSTEM_TIME go out once per simulated second and 50 times per simulated second
(at the first frame at or after each period). SYSTEM_TIME's ``time_unix_usec`` is the simulated
time in us: the only clock of the run. A command with a non-finite value is not applied (the
last one is held, counted as ``bad_commands``).

Authority: only the HIL_ACTUATOR_CONTROLS of this vehicle's own autopilot (this system,
component ``AUTOPILOT_COMPID``) are read; anyone else's are dropped and counted as
``foreign_commands`` (the first sender is logged), so no other party flies the plant past the
autopilot's arming and SPA.

Noise rows come from ``default_rng(seed)`` in blocks: the same stream as the in-process run.

The vehicle is :class:`simulator.vehicle.Simulator`; this module is the process (its command line). ``--vehicles N``
(or ``[[fleet.vehicle]]`` tables): N of them in one world, :mod:`simulator.world`.
"""

from __future__ import annotations

import argparse
import sys

from helisitl.core import scenario as scenario_mod
from helisitl.protocol.constants import EXIT_LOST, SIM_COMPID
from helisitl.transport import bus as busmod
from helisitl.transport.local_line import pin_main_thread

# the vehicle's names, importable from here as before (the process is this module; a vehicle is simulator.vehicle)
from .vehicle import (  # noqa: F401
    CATCH_UP_S,
    RTF_WINDOW_S,
    NoiseStream,
    SilentAutopilot,
    Simulator,
    VehicleLost,
)


def parse_window(text: str) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected T0:T1 in simulated seconds, got {text!r}") from None
    if not 0 <= lo < hi:
        raise argparse.ArgumentTypeError(f"need 0 <= T0 < T1, got {text!r}")
    return lo, hi


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="heli-sim", description="the helicopter simulator process")
    ap.add_argument("--scenario", default="paper", help="shipped name or TOML file (plant, initial state)")
    ap.add_argument("--duration", type=float, help="simulated seconds (default: the scenario's)")
    ap.add_argument("--seed", type=int, help="noise seed (default: the scenario's)")
    ap.add_argument("--sysid", type=int, default=1)
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", action="store_true", help="as fast as the autopilot answers (default)")
    mode.add_argument("--speed", type=float, help="lockstep, but at most this many times real time")
    ap.add_argument(
        "--deadline",
        type=float,
        metavar="MS",
        help="fault injection: hold the last command for a frame not answered within MS wall ms",
    )
    ap.add_argument("--resend", type=float, default=0.5, help="wall seconds before the state is re-sent")
    ap.add_argument("--max-silent", type=int, default=10, help="re-sends in a row before giving up")
    ap.add_argument("--drop-state", type=parse_window, metavar="T0:T1", help="fault injection: withhold ODOMETRY")
    ap.add_argument(
        "--wait-autopilot",
        type=float,
        default=60.0,
        metavar="S",
        help="wall seconds to wait for the autopilot's HEARTBEAT before the first step (0: do not)",
    )
    ap.add_argument("--vehicles", type=int, metavar="N", help="one world of N vehicles, system ids 1..N, each in "
                    "lockstep with its autopilot (simulator/world.py; default: [[fleet.vehicle]] tables)")  # fmt: skip
    busmod.add_bus_arguments(ap)
    return ap


def main(argv=None) -> int:
    a = build_parser().parse_args(argv)
    if a.speed is not None and not a.speed > 0:
        print("heli-sim: --speed must be positive", file=sys.stderr)
        return 2
    if a.deadline is not None and not a.deadline > 0:
        print("heli-sim: --deadline must be positive", file=sys.stderr)
        return 2
    try:
        sc = scenario_mod.parse_file(a.scenario)
    except scenario_mod.ScenarioError as exc:
        print(f"heli-sim: {exc}", file=sys.stderr)
        return 2
    duration = sc.duration if a.duration is None else a.duration
    seed = sc.seed if a.seed is None else a.seed
    if a.vehicles is not None or sc.fleet:  # a world of vehicles (its own module; one vehicle is this one)
        from .world import main_world

        return main_world(a, sc, duration, seed)
    config = busmod.config_from_args(a)
    with busmod.Bus(a.run_id, sysid=a.sysid, compid=SIM_COMPID, name="sim", config=config) as bus:
        sim = Simulator(sc, seed, bus, speed=a.speed, resend_s=a.resend, max_silent=a.max_silent,
                        drop_state=a.drop_state,
                        deadline_s=None if a.deadline is None else a.deadline / 1e3)  # fmt: skip
        try:
            if a.wait_autopilot > 0:
                sim.wait_for_autopilot(a.wait_autopilot)
            pin_main_thread()  # the sessions are open: their threads stay off the pair's CPU
            counters = sim.run(duration)
        except SilentAutopilot as exc:
            print(f"heli-sim: stopped: {exc}", file=sys.stderr)
            bus.log(f"stopped: {exc}", 40)
            return 3
        except VehicleLost as exc:
            print(f"heli-sim: {exc}", file=sys.stderr)
            bus.log(str(exc), 50)
            return EXIT_LOST
        except KeyboardInterrupt:
            return 130
        summary = ", ".join(f"{v} {k}" for k, v in counters.items())
        bus.log(f"finished: {summary}")
    print(f"heli-sim: {summary}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
