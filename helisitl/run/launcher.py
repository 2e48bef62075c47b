"""``heli-sitl run`` as separate processes: recorder, autopilot and simulator on the embedded bus.

    launcher (bus hub, ground-station link) ── heli-log record ── heli-autopilot ── heli-sim

The launcher listens on one free loopback port and the children connect to it (zenoh
gossip then links them directly; no router). It waits for the recorder's liveliness and
the autopilot's HEARTBEAT, loads the scenario into the autopilot over MAVLink (boundaries
and trajectory as HELI_BOUNDARY / HELI_TRAJECTORY, each acknowledged: the path a mission
script takes), arms, switches to trajectory, then starts the simulator and shows a progress
bar in simulated time with the live real-time factor (the simulator's NAMED_VALUE_FLOAT
``rtf``). When the simulator finishes, autopilot and recorder are stopped with SIGINT (the log
is finished properly) and the metrics are computed from the log. A child that dies is reported
with its exit status and the run fails; Ctrl-C stops every child and still leaves a valid log.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

from helisitl.logs.recorder import collect_run_metadata
from helisitl.protocol.constants import AXIS_NAMES, GCS_COMPID, GCS_SYSID, SIM_COMPID, TRAJECTORY_AXES
from helisitl.transport import bus as busmod

from . import metrics

EXIT_LOST = 4  # heli-sim's exit status for a lost vehicle (simulator.process.EXIT_LOST)

LAUNCHER_SYSID, LAUNCHER_COMPID = GCS_SYSID, GCS_COMPID  # the launcher speaks as a ground station


class ChildFailed(RuntimeError):
    pass


class Child:
    def __init__(self, name: str, args: list[str]):
        self.name = name
        self.proc = subprocess.Popen([sys.executable, "-m", *args], stdin=subprocess.DEVNULL)

    def check(self) -> None:
        code = self.proc.poll()
        if code is not None:
            raise ChildFailed(f"{self.name} exited with status {code}")

    def stop(self, timeout: float = 15.0) -> int | None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode


def run(
    sc,
    scenario_arg: str,
    *,
    duration: float,
    seed: int,
    speed: float | None,
    log_path: str | None,
    udp: str | None,
    quiet: bool = False,
    deadline_ms: float | None = None,
    udp_all: bool = False,
) -> tuple[dict, Path, dict]:
    """Fly ``sc`` as separate processes; returns (metrics, log path, pacing: the simulator's achieved
    real-time factor ``rtf`` and its count of ``held`` commands, None if it never reported)."""
    from gcs import Vehicle
    from gcs.transport import BusTransport
    from helisitl.logs.logseries import series_from_log

    run_id = f"{sc.name}-{uuid.uuid4().hex[:8]}"
    log = Path(log_path) if log_path else Path("logs") / f"{run_id}.mcap"
    log.parent.mkdir(parents=True, exist_ok=True)
    port = busmod.free_tcp_port()
    member = ["--run-id", run_id, *busmod.BusConfig.member(port).to_args()]
    meta = collect_run_metadata(scenario=scenario_arg, seed=seed, duration=duration,
                                mode="lockstep" if speed is None else f"speed {speed}",
                                thrust_fullscale=sc.gains.thrust_fullscale,
                                torque_fullscale=sc.gains.torque_fullscale, dt=sc.control_dt_us * 1e-6,
                                plant_dt=sc.dt, control_rate_hz=sc.control_rate_hz)  # fmt: skip
    children: list[Child] = []
    bridge = None
    with busmod.Bus(run_id, LAUNCHER_SYSID, LAUNCHER_COMPID, "launcher", busmod.BusConfig.hub(port)) as bus:
        try:
            recorder = Child(
                "recorder",
                [
                    "helisitl.logs.logcli",
                    "record",
                    *member,
                    "--out",
                    str(log),
                    "--meta-json",
                    json.dumps(meta),
                    "--stop-when-gone",
                    "launcher",
                ],
            )
            children.append(recorder)
            if bus.wait_for_peer("recorder", timeout=60.0) is None:
                recorder.check()
                raise ChildFailed("the recorder did not join the bus within 60 s")
            autopilot = Child("autopilot", ["autopilot.process", "--scenario", scenario_arg, *member])
            children.append(autopilot)
            # the vehicle's subscriptions are closed before the flight: unread, they would block the bus
            with Vehicle(BusTransport(bus)) as vehicle:
                _wait(lambda: _heartbeat(vehicle), children, "the autopilot's HEARTBEAT", 120.0)
                load_scenario(vehicle, sc)
                vehicle.action.arm()
                vehicle.action.set_mode("trajectory")
            if udp:
                from helisitl.transport.bridge import start_bridge

                bridge = start_bridge(bus, udp, everything=udp_all)
            clock = bus.subscribe("SYSTEM_TIME", capacity=4, lossy=True)
            rates = bus.subscribe(f"*/{SIM_COMPID}/mav/NAMED_VALUE_FLOAT", capacity=64, lossy=True)
            held = bus.subscribe(f"*/{SIM_COMPID}/mav/NAMED_VALUE_INT", capacity=64, lossy=True)
            sim_args = ["simulator.process", "--scenario", scenario_arg, "--duration", repr(duration),
                        "--seed", str(seed), *member]  # fmt: skip
            if speed is not None:
                sim_args += ["--speed", repr(speed)]
            if deadline_ms is not None:
                sim_args += ["--deadline", repr(deadline_ms)]
            sim = Child("simulator", sim_args)
            children.append(sim)
            pacing = _progress(sim, clock, rates, children, duration, quiet)
            for msg in rates.drain():
                pacing[msg.name] = msg.value
            for msg in held.drain():
                pacing[msg.name] = msg.value
            if sim.proc.returncode not in (0, EXIT_LOST):
                raise ChildFailed(f"simulator exited with status {sim.proc.returncode}")
        finally:
            if bridge is not None:
                bridge.close()
            for child in reversed(children):
                child.stop()
    series = series_from_log(log, sc.gains.thrust_fullscale, sc.gains.torque_fullscale, sc.control_dt_us * 1e-6)
    series["lost"] = sim.proc.returncode == EXIT_LOST
    pace = {"rtf": pacing.get("rtf_run"), "held": pacing.get("held")}
    return metrics.compute(series), log, pace


def _heartbeat(vehicle) -> bool:
    vehicle.pump()
    if "HEARTBEAT" in vehicle.last:
        return True
    time.sleep(0.05)
    return False


def load_scenario(vehicle, sc) -> None:
    """The scenario's references into the autopilot, as a mission script would send them:
    boundaries first (the SPA needs them), then the trajectory, each acknowledged."""
    for axis, name in enumerate(AXIS_NAMES):
        vehicle.boundaries.set(axis, sc.lower[name], sc.upper[name])
    for axis in TRAJECTORY_AXES:
        vehicle.trajectory.set(axis, sc.trajectory[AXIS_NAMES[axis]])


def _wait(predicate, children, what: str, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for child in children:
            child.check()
        if predicate():
            return
    raise ChildFailed(f"no {what} within {timeout} s")


def _progress(sim: Child, clock, rates, children, duration: float, quiet: bool) -> dict:
    """The bar until the simulator exits; returns the last named values (rtf, rtf_run) it sent."""
    from tqdm import tqdm

    # disable=None: no bar when stderr is not a terminal (CI logs stay readable)
    bar = None if quiet else tqdm(total=round(duration), unit="sim s", file=sys.stderr, leave=False, disable=None,
                                  mininterval=0.5, bar_format="{desc} {bar} {n:.0f}/{total:.0f} sim s "
                                  "[{elapsed}] {postfix}")  # fmt: skip
    shown, values = 0.0, {}
    try:
        while sim.proc.poll() is None:
            for child in children:
                if child is not sim:
                    child.check()
            msg = clock.recv(timeout=0.25)
            for named in rates.drain():
                values[named.name] = named.value
            if msg is not None and bar is not None:
                t_sim = msg.time_unix_usec * 1e-6
                if "rtf" in values:
                    bar.set_postfix_str(f"x{values['rtf']:.2f} real time", refresh=False)
                bar.update(t_sim - shown)
                shown = t_sim
    finally:
        if bar is not None:
            bar.close()
    return values
