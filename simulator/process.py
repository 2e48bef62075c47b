"""``heli-sim``: the simulator process, a thin shell around ``simulator.dynamics``.

Lockstep (ARCHITECTURE.md, the default): publish the state of step k as ODOMETRY stamped
``time_usec = k*dt``, wait for the HIL_ACTUATOR_CONTROLS that echoes that stamp, apply it,
step. A wall-clock timeout re-sends the state (counted); ``--max-silent`` timeouts in a row
stop the simulator with a clear message and exit status 3.

Real time (``--speed X``): the step from t to t + dt is taken at wall time (t + dt)/X with
the newest command that has arrived (zero-order hold); when the answer to the state at t has
not arrived by then, the step is counted as late.

Every step also carries HELI_SIM_TRUTH (d1, d2 and the model-uncertainty terms, for the
observer metrics); HEARTBEAT and SYSTEM_TIME go out once per simulated second and 50 times
per simulated second. SYSTEM_TIME's ``time_unix_usec`` is the simulated time in us: the only
clock of the run. ``--drop-state T0:T1`` (fault injection) withholds ODOMETRY between those
simulated times and sends SYSTEM_TIME every step instead, so the autopilot's state-loss
failsafe can be exercised; meanwhile the plant holds the last command (nothing to wait for).

Noise rows come from ``default_rng(seed)`` in blocks: the same stream as the in-process run.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from helisitl.core import scenario as scenario_mod
from helisitl.core.wire_state import ODOMETRY_FIELDS, denormalise_command, round_float32, state_to_odometry
from helisitl.protocol import codec
from helisitl.protocol.constants import (
    AUTOPILOT_COMPID,
    MAV_AUTOPILOT_INVALID,
    MAV_STATE_ACTIVE,
    MAV_TYPE_GENERIC,
    SIM_COMPID,
)
from helisitl.transport import bus as busmod

from . import params as params_mod
from .dynamics import STATE_SIZE, step_into, truth_into
from .dynamics import lost as vehicle_lost

EXIT_LOST = 4  # exit status when the vehicle is lost (the run's log is still complete up to then)
NOISE_BLOCK = 4096
SYSTEM_TIME_PERIOD_US = 20_000
HEARTBEAT_PERIOD_US = 1_000_000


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


class SilentAutopilot(RuntimeError):
    pass


class VehicleLost(RuntimeError):
    """The state left the simulated world (non-finite or more than 1 km out): the run ends here."""


class Simulator:
    """``sc``: the parsed scenario (:class:`helisitl.core.scenario.ScenarioData`); the plant's
    parameters are built from it unless ``plant`` is given."""

    def __init__(
        self,
        sc,
        seed: int,
        bus,
        *,
        speed: float | None = None,
        resend_s: float = 0.5,
        max_silent: int = 10,
        drop_state: tuple[float, float] | None = None,
        plant=None,
    ):
        self.sc, self.bus, self.speed = sc, bus, speed
        self.plant = params_mod.from_scenario(sc) if plant is None else plant
        self.resend_s, self.max_silent = resend_s, max_silent
        self.drop_us = None if drop_state is None else (int(drop_state[0] * 1e6), int(drop_state[1] * 1e6))
        self.controls = bus.subscribe("HIL_ACTUATOR_CONTROLS")
        self.x = sc.x0.copy()
        self.x_next = np.empty(STATE_SIZE)
        self.fields = np.empty(ODOMETRY_FIELDS)
        self.truth = np.empty(12)
        self.cmd = np.zeros(4)
        self.noise = NoiseStream(seed)
        self.counters = {"steps": 0, "resends": 0, "stale": 0, "late": 0, "withheld": 0}
        # load the compiled functions now (numba's cache), not during the first steps of the run
        step_into(self.x, self.cmd, 0.0, sc.dt, np.zeros(6), self.plant, self.x_next)
        truth_into(self.x, self.cmd, 0.0, self.plant, self.truth)
        state_to_odometry(self.x, self.fields)
        round_float32(self.fields)

    def _publish_state(self, t_us: int) -> bool:
        """Publish the state of this step; False when fault injection withholds it."""
        mav = self.bus.mav
        dropped = self.drop_us is not None and self.drop_us[0] <= t_us < self.drop_us[1]
        if dropped:
            self.bus.publish(mav.system_time_encode(t_us, t_us // 1000))
            return False
        self.bus.publish(codec.odometry(t_us, self.fields))
        return True

    def _housekeeping(self, t_us: int) -> None:
        if t_us % SYSTEM_TIME_PERIOD_US == 0:
            self.bus.publish(self.bus.mav.system_time_encode(t_us, t_us // 1000))
        if t_us % HEARTBEAT_PERIOD_US == 0:
            self.bus.publish(self.bus.mav.heartbeat_encode(MAV_TYPE_GENERIC, MAV_AUTOPILOT_INVALID, 0, 0,
                                                           MAV_STATE_ACTIVE))  # fmt: skip

    def _apply(self, msg) -> None:
        a = self.sc.actuators
        denormalise_command(codec.command_controls(msg), a["thrust_fullscale"], a["torque_fullscale"], self.cmd)

    def _await_command(self, t_us: int) -> None:
        silent = 0
        while True:
            msg = self.controls.recv(timeout=self.resend_s)
            if msg is None:
                silent += 1
                if silent >= self.max_silent:
                    raise SilentAutopilot(
                        f"no actuator command for t = {t_us / 1e6:.3f} s after {silent} waits of {self.resend_s} s "
                        f"(is heli-autopilot running on run id {self.bus.run_id!r}?)"
                    )
                self.counters["resends"] += 1
                self._publish_state(t_us)
                continue
            if msg.time_usec == t_us:
                self._apply(msg)
                return
            self.counters["stale"] += 1  # an answer to an earlier, re-sent state

    def _take_newest_command(self, t_us: int, expected: bool) -> None:
        """Real time: the newest command; an answer to this state still in flight gets a short grace
        (half a step of wall time), so that one slow round trip does not cost a step."""
        newest = None
        for msg in self.controls.drain():
            newest = msg
        if expected and (newest is None or newest.time_usec < t_us):
            deadline = time.monotonic() + 0.5 * self.sc.dt / self.speed
            while (remaining := deadline - time.monotonic()) > 0:
                msg = self.controls.recv(timeout=remaining)
                if msg is None:
                    break
                newest = msg
                if msg.time_usec >= t_us:
                    break
            if newest is None or newest.time_usec < t_us:
                self.counters["late"] += 1  # no answer to this state: the last command is held
        if newest is not None:
            self._apply(newest)

    def wait_for_autopilot(self, timeout_s: float) -> None:
        """Start only once the autopilot beats (it does so after loading its compiled code)."""
        beats = self.bus.subscribe(f"{self.bus.sysid}/{AUTOPILOT_COMPID}/mav/HEARTBEAT")
        deadline = time.monotonic() + timeout_s
        try:
            while time.monotonic() < deadline:
                if beats.recv(timeout=0.5) is not None:
                    return
        finally:
            beats.close()
        raise SilentAutopilot(
            f"no autopilot HEARTBEAT (system {self.bus.sysid}, component {AUTOPILOT_COMPID}) within "
            f"{timeout_s} s "
            f"on run id {self.bus.run_id!r}"
        )

    def run(self, duration: float, progress=None) -> dict:
        sc = self.sc
        n = int(round(duration / sc.dt))
        wall0 = time.monotonic()
        self.counters["wall_s"] = 0.0
        for k in range(n):
            t_us = k * sc.dt_us
            t = t_us * 1e-6
            state_to_odometry(self.x, self.fields)
            round_float32(self.fields)
            self._housekeeping(t_us)
            published = self._publish_state(t_us)
            if not published:
                self.counters["withheld"] += 1  # no state went out: nothing to answer, the command is held
            if self.speed is None:
                if published:
                    self._await_command(t_us)
            else:
                # the step from t to t + dt happens at wall time (t + dt)/speed: the answer to this
                # state has had a whole step to arrive, so a keeping-up autopilot flies the lockstep
                # trajectory; otherwise the last command is held and the step counted as late
                delay = wall0 + (t + sc.dt) / self.speed - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                self._take_newest_command(t_us, published)
            truth_into(self.x, self.cmd, t, self.plant, self.truth)
            self.bus.publish(codec.sim_truth(t_us, self.truth))
            step_into(self.x, self.cmd, t, sc.dt, self.noise.next(), self.plant, self.x_next)
            self.x[:] = self.x_next
            self.counters["steps"] = k + 1
            if vehicle_lost(self.x):
                raise VehicleLost(f"vehicle lost at t = {t + sc.dt:.3f} s (state {np.round(self.x[:3], 1)})")
            if progress is not None and k % 1000 == 0:
                progress(t)
        self.counters["wall_s"] = round(time.monotonic() - wall0, 3)
        return self.counters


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
    mode.add_argument("--lockstep", action="store_true", help="advance only on the matching command (default)")
    mode.add_argument("--speed", type=float, help="real time times this factor, holding the last command")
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
    busmod.add_bus_arguments(ap)
    return ap


def main(argv=None) -> int:
    a = build_parser().parse_args(argv)
    if a.speed is not None and not a.speed > 0:
        print("heli-sim: --speed must be positive", file=sys.stderr)
        return 2
    try:
        sc = scenario_mod.load(a.scenario)
    except scenario_mod.ScenarioError as exc:
        print(f"heli-sim: {exc}", file=sys.stderr)
        return 2
    duration = sc.duration if a.duration is None else a.duration
    seed = sc.seed if a.seed is None else a.seed
    config = busmod.config_from_args(a)
    with busmod.Bus(a.run_id, sysid=a.sysid, compid=SIM_COMPID, name="sim", config=config) as bus:
        sim = Simulator(sc, seed, bus, speed=a.speed, resend_s=a.resend, max_silent=a.max_silent,
                        drop_state=a.drop_state)  # fmt: skip
        try:
            if a.wait_autopilot > 0:
                sim.wait_for_autopilot(a.wait_autopilot)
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
