"""``heli-sitl run`` as separate processes: recorder, autopilot and simulator on the embedded bus.

    launcher (bus hub, ground-station link) ── heli-log record ── heli-autopilot ── heli-sim

The launcher listens on one free loopback port and the children connect to it (zenoh
gossip then links them directly; no router). It waits for the recorder's liveliness and
the autopilot's HEARTBEAT, loads the scenario into the autopilot over MAVLink (boundaries
and trajectory as HELI_BOUNDARY / HELI_TRAJECTORY, each acknowledged: the path a mission
script takes), arms, switches to trajectory, then starts the simulator and shows a progress
bar in simulated time with the live real-time factor (the simulator's NAMED_VALUE_FLOAT
``rtf``). When the simulator finishes, autopilot and recorder are stopped with SIGINT (the log
is finished properly) and the metrics are computed from the log. Ctrl-C stops every child and
still leaves a valid log.

Supervision (issue 12). Every child runs in a process group of its own through
:mod:`helisitl.run.guard` (the kernel kills it if the launcher dies, however it dies). The launcher
fails the run and names the child when one exits (its status), is stopped (SIGSTOP: seen in /proc
for :data:`STOPPED_S`) or, once the flight has started, when simulated time does not advance for
:data:`NO_PROGRESS_S` wall seconds (the SYSTEM_TIME the simulator sends 50 times per simulated second,
read from its own key ``1/<SIM_COMPID>/mav/SYSTEM_TIME`` only: a SYSTEM_TIME on any other key, say one a UDP
client sent through the bridge, moves no clock and is counted: the run summary says how many)
while the simulator and the autopilot sit idle (a hang), or for :data:`BUSY_STALL_S` while they run or
wait for a CPU (an overloaded machine slows simulated time down; it is said once, not failed at once).
A stalled pair prints the Python stacks of its threads (SIGUSR1, :mod:`helisitl.run.guard`) first.
SIGTERM is handled like Ctrl-C within a bound: every child gets SIGINT at once and its group SIGKILL
after :data:`TERM_GRACE_S`, so nothing is left 5 s later. An unwritable log path fails before any
child starts. Metrics are printed only from a complete log: a log without its summary, whose
recorder failed or lost frames, or that ends before the simulator did fails the run and says what
is missing.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

from helisitl.logs.recorder import VEHICLE_SYSID, collect_run_metadata
from helisitl.protocol.constants import AXIS_NAMES, GCS_COMPID, GCS_SYSID, SIM_COMPID, TRAJECTORY_AXES
from helisitl.transport import bus as busmod

from . import guard, metrics, placement

STOPPED_S = 1.0  # a child stopped (SIGSTOP) this long fails the run
NO_PROGRESS_S = 2.0  # simulated time standing still this long (wall), the pair idle, fails the run
BUSY_STALL_S = 30.0  # ... and this long while the pair is busy or waiting for a CPU (an overloaded machine)
BUSY_SHARE = 0.25  # the pair is busy when it ran, or was runnable, this share of the stalled time
STACKS_WAIT_S = 0.5  # wall seconds the stalled pair gets to print its stacks (SIGUSR1) before the stop
START_S = 120.0  # the simulator's first SYSTEM_TIME may take this long (imports, compiled code caches)
STOP_S = 15.0  # wall seconds the children get to stop on SIGINT at the end of a run
TERM_GRACE_S = 3.0  # ... and after the launcher's own SIGTERM, before their groups are killed
SYSTEM_TIME_PERIOD_US = 20_000  # the simulator's SYSTEM_TIME period (simulator.process), 50 Hz simulated
END_TOLERANCE_S = 0.1  # a complete log reaches the simulator's end within this (simulated s)
PROGRESS_POLL_S = 0.1  # wall seconds between the progress loop's looks at the clock and the children
EXIT_LOST = 4  # heli-sim's exit status for a lost vehicle (simulator.process.EXIT_LOST)

LAUNCHER_SYSID, LAUNCHER_COMPID = GCS_SYSID, GCS_COMPID  # the launcher speaks as a ground station


class ChildFailed(RuntimeError):
    pass


class Terminated(KeyboardInterrupt):
    """SIGTERM to the launcher: stop like Ctrl-C, within :data:`TERM_GRACE_S`."""


def _on_sigterm(signum, frame):
    raise Terminated()


def _proc_stat(pid: int) -> list[str]:
    """The fields of /proc/PID/stat after the command name (state first); [] if unknown."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return []


def process_state(pid: int) -> str:
    """The state letter of a process in /proc (R, S, D, T stopped, t traced, Z zombie); "" if unknown."""
    fields = _proc_stat(pid)
    return fields[0] if fields else ""


class Child:
    def __init__(self, name: str, args: list[str], env: dict | None = None):
        self.name = name
        self.stopped_since: float | None = None
        # through the guard: the kernel kills the child if the launcher dies, however it dies; a process
        # group of its own, so that a stuck one is killed with whatever it started
        env = {**os.environ, **(env or {}), guard.PARENT_ENV: str(os.getpid())}
        self.proc = subprocess.Popen([sys.executable, "-m", "helisitl.run.guard", *args], stdin=subprocess.DEVNULL,
                                     env=env, process_group=0)  # fmt: skip

    def check(self, now: float | None = None) -> None:
        code = self.proc.poll()
        if code is not None:
            raise ChildFailed(f"{self.name} exited with status {code}")
        if process_state(self.proc.pid) in ("T", "t"):
            now = time.monotonic() if now is None else now
            if self.stopped_since is None:
                self.stopped_since = now
            elif now - self.stopped_since >= STOPPED_S:
                raise ChildFailed(f"{self.name} (pid {self.proc.pid}) is stopped (SIGSTOP), for "
                                  f"{now - self.stopped_since:.1f} s")  # fmt: skip
        else:
            self.stopped_since = None

    def _signal(self, *signals) -> None:
        if self.proc.poll() is None:
            for sig in signals:
                try:
                    self.proc.send_signal(sig)
                except ProcessLookupError:
                    pass

    def dump_stacks(self) -> None:
        """SIGUSR1: the child prints the Python stack of each of its threads to stderr (guard.py)."""
        self._signal(signal.SIGUSR1)

    def interrupt(self) -> None:
        """SIGINT, and SIGCONT for a stopped child so that it can act on it."""
        self._signal(signal.SIGINT, signal.SIGCONT)

    def resume(self) -> None:
        """SIGCONT: a stopped child would hold up the others' goodbyes (their sessions flush towards it)."""
        self._signal(signal.SIGCONT)

    def kill_group(self) -> None:
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        self.proc.wait()

    def stop(self, timeout: float = STOP_S) -> int | None:
        if self.proc.poll() is None:
            self.interrupt()
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.kill_group()
        return self.proc.returncode


def stop_all(children: list[Child], budget: float) -> None:
    """SIGINT to every child at once; a child's group is killed once ``budget`` wall seconds are over."""
    for child in children:
        child.interrupt()
    deadline = time.monotonic() + budget
    for child in children:
        try:
            child.proc.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            child.kill_group()


def check_log_path(log: Path) -> None:
    """Fail before any child starts when the log cannot be written (the recorder would only say so late):
    the file is opened for appending, as a test that holds for root too, and removed if it was new."""
    existed = log.exists()
    try:
        log.parent.mkdir(parents=True, exist_ok=True)
        with open(log, "ab"):
            pass
    except OSError as exc:
        raise ChildFailed(f"cannot write the log {log}: {exc.strerror or exc}") from None
    if not existed:
        log.unlink(missing_ok=True)


def check_log(log: Path, duration_s: float | None, recorder_status: int | None) -> None:
    """Raise ChildFailed unless ``log`` is complete: finished by its recorder, nothing lost, reaching
    ``duration_s`` of simulated time (None: the simulator stopped early, e.g. a lost vehicle)."""
    from helisitl.logs.recorder import RECORDER_METADATA, read_log

    problems = []
    if recorder_status not in (0, None):
        problems.append(f"the recorder exited with status {recorder_status}")
    reader = read_log(log)
    counts = reader.metadata.get(RECORDER_METADATA)
    if reader.truncated or counts is None:
        problems.append("the file has no summary (the recorder did not finish it; readable to its last flush)")
    else:
        lost, steps = int(counts.get("lost", "0")), int(counts.get("lost_steps", "0"))
        if lost or steps:
            sources = ", ".join(f"{k[5:]}: {v}" for k, v in counts.items() if k.startswith("lost."))
            problems.append(f"the recorder lost at least {lost} frames of the vehicle ({sources}) and {steps} of "
                            f"the simulator's control steps")  # fmt: skip
        end_s = int(counts.get("last_time_usec", "0")) * 1e-6
        if duration_s is not None and end_s < duration_s - END_TOLERANCE_S:
            problems.append(f"it ends at {end_s:.2f} s of simulated time, the run flew {duration_s:g} s")
    if problems:
        raise ChildFailed(f"the log {log} is incomplete: " + "; ".join(problems))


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
    controller: str | None = None,
    udp_key: bytes | None = None,
    stall_s: float = NO_PROGRESS_S,
    bus_signing: bool = False,
    pin: bool = False,
    live: list[str] | None = None,
) -> tuple[dict, Path, dict]:
    """Fly ``sc`` as separate processes; returns (metrics, log path, pacing: the simulator's achieved
    real-time factor ``rtf`` and its count of ``held`` commands, None if it never reported, and
    ``ignored_clock``: the SYSTEM_TIMEs not from the simulator, see :class:`gcs.transport.SimulatorClock`).
    ``udp_key``: MAVLink 2 signing key of the UDP bridge (None: unsigned); ``stall_s``: wall seconds
    without simulated-time progress that fail the run; ``bus_signing``: every frame on the bus signed with
    a key drawn for this run (handed to the children in their environment); ``pin``: the simulator and
    the autopilot on one CPU, the recorder and this process on the others (:mod:`.placement`; nothing
    pinned with fewer than two CPUs or none free); ``live``: the arguments of a ``heli-gcs live`` child
    (``--live [HOST:]PORT`` ...), started before the simulator. Raises ChildFailed naming what failed."""

    run_id = f"{sc.name}-{uuid.uuid4().hex[:8]}"
    log = Path(log_path) if log_path else Path("logs") / f"{run_id}.mcap"
    check_log_path(log)
    port = busmod.free_tcp_port()
    member = ["--run-id", run_id, *busmod.BusConfig.member(port).to_args()]
    meta = collect_run_metadata(scenario=scenario_arg, seed=seed, duration=duration,
                                mode="lockstep" if speed is None else f"speed {speed}",
                                thrust_fullscale=sc.gains.thrust_fullscale,
                                torque_fullscale=sc.gains.torque_fullscale, dt=sc.control_dt_us * 1e-6,
                                plant_dt=sc.dt, control_rate_hz=sc.control_rate_hz,
                                controller=controller or sc.controller_name)  # fmt: skip
    children: list[Child] = []
    cpus = placement.reserve() if pin else None
    if cpus is not None:
        meta["cpus"] = cpus.describe()
        own = os.sched_getaffinity(0)
        os.sched_setaffinity(0, cpus.others)  # this thread, and the bus's threads it is about to start
    previous = signal.signal(signal.SIGTERM, _on_sigterm) if _main_thread() else None
    try:
        return _fly(sc, scenario_arg, run_id, log, port, member, meta, children, duration=duration, seed=seed,
                    speed=speed, udp=udp, quiet=quiet, deadline_ms=deadline_ms, udp_all=udp_all,
                    controller=controller, udp_key=udp_key, stall_s=stall_s,
                    bus_key=os.urandom(32) if bus_signing else None, cpus=cpus, live=live)  # fmt: skip
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
        if cpus is not None:
            os.sched_setaffinity(0, own)
            cpus.release()


def _main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


def _fly(sc, scenario_arg, run_id, log, port, member, meta, children, *, duration, seed, speed, udp, quiet,
         deadline_ms, udp_all, controller, udp_key, stall_s, bus_key, cpus, live=None):  # fmt: skip
    from gcs import Vehicle
    from gcs.transport import BusTransport, SimulatorClock
    from helisitl.logs.logseries import series_from_log

    bridge = None
    sim = None
    env = {busmod.SIGNING_KEY_ENV: bus_key.hex()} if bus_key is not None else {}
    pair_env, others_env = (env, env) if cpus is None else ({**env, **cpus.env(True)}, {**env, **cpus.env(False)})
    config = dataclasses.replace(busmod.BusConfig.hub(port), signing_key=bus_key)
    with busmod.Bus(run_id, LAUNCHER_SYSID, LAUNCHER_COMPID, "launcher", config) as bus:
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
                others_env,
            )
            children.append(recorder)
            _wait_for_recorder(bus, recorder, 60.0)
            chosen = ["--controller", controller] if controller else []
            autopilot = Child(
                "autopilot", ["autopilot.process", "--scenario", scenario_arg, *chosen, *member], pair_env
            )
            children.append(autopilot)
            # the vehicle's subscriptions are closed before the flight: unread, they would block the bus
            with Vehicle(BusTransport(bus)) as vehicle:
                _wait(lambda: _heartbeat(vehicle), children, "the autopilot's HEARTBEAT", 120.0)
                load_scenario(vehicle, sc)
                vehicle.action.arm()
                vehicle.action.set_mode("trajectory")
            if udp:
                from helisitl.transport.bridge import start_bridge

                bridge = start_bridge(bus, udp, everything=udp_all, key=udp_key)
            if live:  # the live view: one more ground-side reader, off the pair's CPU (gcs.live.process)
                children.append(Child("live", ["gcs.live.process", *member, *live], others_env))
            clock = SimulatorClock(bus, VEHICLE_SYSID)
            rates = bus.subscribe(f"{VEHICLE_SYSID}/{SIM_COMPID}/mav/NAMED_VALUE_FLOAT", capacity=64, lossy=True)
            held = bus.subscribe(f"{VEHICLE_SYSID}/{SIM_COMPID}/mav/NAMED_VALUE_INT", capacity=64, lossy=True)
            sim_args = ["simulator.process", "--scenario", scenario_arg, "--duration", repr(duration),
                        "--seed", str(seed), *member]  # fmt: skip
            if speed is not None:
                sim_args += ["--speed", repr(speed)]
            if deadline_ms is not None:
                sim_args += ["--deadline", repr(deadline_ms)]
            sim = Child("simulator", sim_args, pair_env)
            children.append(sim)
            try:
                pacing = _progress(sim, clock, rates, children, duration, quiet, stall_s)
            finally:
                clock.close()
                if clock.ignored:
                    print(f"heli-sitl: ignored {clock.ignored} SYSTEM_TIME not from the simulator (key "
                          f"{VEHICLE_SYSID}/{SIM_COMPID}): they moved no clock", file=sys.stderr)  # fmt: skip
            pacing["ignored_clock"] = clock.ignored
            for msg in rates.drain():
                pacing[msg.name] = msg.value
            for msg in held.drain():
                pacing[msg.name] = msg.value
            if sim.proc.returncode not in (0, EXIT_LOST):
                raise ChildFailed(f"simulator exited with status {sim.proc.returncode}")
        except ChildFailed as exc:
            print(f"heli-sitl: {exc}: stopping the run", file=sys.stderr, flush=True)  # now, not after the stops
            raise
        except Terminated:
            if bridge is not None:
                bridge.close()
                bridge = None
            stop_all(children, TERM_GRACE_S)
            raise
        finally:
            if bridge is not None:
                bridge.close()
            for child in children:
                child.resume()
            for child in reversed(children):
                child.stop()
    recorder_status = children[0].proc.returncode
    check_log(log, duration if sim.proc.returncode == 0 else None, recorder_status)
    series = series_from_log(log, sc.gains.thrust_fullscale, sc.gains.torque_fullscale, sc.control_dt_us * 1e-6)
    series["lost"] = sim.proc.returncode == EXIT_LOST
    pace = {"rtf": pacing.get("rtf_run"), "held": pacing.get("held"), "ignored_clock": pacing["ignored_clock"]}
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


def _wait_for_recorder(bus, recorder: Child, timeout: float) -> None:
    """The recorder's liveliness (it is subscribed); its exit (e.g. an unwritable log) is seen at once."""
    deadline = time.monotonic() + timeout
    with bus.watch_peers(name="recorder") as watch:
        while time.monotonic() < deadline:
            recorder.check()
            event = watch.recv(0.1)
            if event is not None and event.alive:
                return
    recorder.check()
    raise ChildFailed(f"the recorder did not join the bus within {timeout:g} s")


def _wait(predicate, children, what: str, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for child in children:
            child.check()
        if predicate():
            return
    raise ChildFailed(f"no {what} within {timeout} s")


def _cpu_ticks(pid: int) -> int:
    """User + system CPU time of a process in clock ticks (/proc); 0 if unknown."""
    fields = _proc_stat(pid)
    try:
        return int(fields[11]) + int(fields[12])
    except (IndexError, ValueError):
        return 0


class StallWatch:
    """How busy the lockstep pair has been since simulated time last moved: the share of the looks at
    which one of them was running or runnable (R), and the CPU time they used. A hung lockstep sleeps;
    a starved one is runnable. Only a hang fails after NO_PROGRESS_S."""

    TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")

    def __init__(self, pids: list[int]):
        self.pids = pids
        self.moved()

    def moved(self) -> None:
        self.looks = self.runnable = 0
        self.cpu0 = sum(_cpu_ticks(p) for p in self.pids)

    def look(self) -> None:
        self.looks += 1
        self.runnable += any(process_state(p) == "R" for p in self.pids)

    def busy(self, stalled_s: float) -> tuple[bool, str]:
        """(busy, what was seen) over the ``stalled_s`` wall seconds since the last move."""
        cpu = (sum(_cpu_ticks(p) for p in self.pids) - self.cpu0) * self.TICK_S
        share = self.runnable / max(self.looks, 1)
        seen = f"the simulator and the autopilot used {cpu:.2f} s CPU and were runnable at {share:.0%} of looks"
        return (cpu >= BUSY_SHARE * stalled_s or share >= BUSY_SHARE), seen


def _stall_bound(first_t_us: int | None, last_t_us: int | None, duration: float, stall_s: float) -> float:
    """Wall seconds simulated time may stand still: long until it first moves (start-up; the first answers
    may load compiled code) and after the last SYSTEM_TIME (the simulator is finishing: summary, goodbye),
    ``stall_s`` in flight."""
    if last_t_us is None or last_t_us == first_t_us:
        return START_S
    if last_t_us >= duration * 1e6 - 2 * SYSTEM_TIME_PERIOD_US:
        return STOP_S
    return stall_s


def _progress(sim: Child, clock, rates, children, duration: float, quiet: bool, stall_s: float) -> dict:
    """The bar until the simulator exits; returns the last named values (rtf, rtf_run) it sent. Fails
    (ChildFailed) on a dead or stopped child, or when simulated time stands still for ``stall_s``."""
    from tqdm import tqdm

    # disable=None: no bar when stderr is not a terminal (CI logs stay readable)
    bar = None if quiet else tqdm(total=round(duration), unit="sim s", file=sys.stderr, leave=False, disable=None,
                                  mininterval=0.5, bar_format="{desc} {bar} {n:.0f}/{total:.0f} sim s "
                                  "[{elapsed}] {postfix}")  # fmt: skip
    shown, values = 0.0, {}
    first_t = last_t = None
    moved_at = time.monotonic()
    pair = [c for c in children if c.name in ("simulator", "autopilot")]
    watch, warned = StallWatch([c.proc.pid for c in pair]), False
    try:
        while sim.proc.poll() is None:
            now = time.monotonic()
            for child in children:
                if child is not sim:
                    child.check(now)
            if process_state(sim.proc.pid) in ("T", "t"):
                sim.check(now)
            # ten looks a second: the bar and the supervision need no more, and each wake-up of this
            # process costs the lockstep pair a share of the 2 cores (a wake-up per SYSTEM_TIME did)
            time.sleep(PROGRESS_POLL_S)
            ticks = clock.drain()
            msg = ticks[-1] if ticks else None
            now = time.monotonic()
            for named in rates.drain():
                values[named.name] = named.value
            watch.look()
            if msg is not None and (last_t is None or msg.time_unix_usec > last_t):
                last_t, moved_at = msg.time_unix_usec, now
                first_t = last_t if first_t is None else first_t
                watch.moved()
            elif now - moved_at > (bound := _stall_bound(first_t, last_t, duration, stall_s)) \
                    and sim.proc.poll() is None:  # fmt: skip
                sim.check(now)
                busy, seen = watch.busy(now - moved_at)
                at = "before its first step" if last_t == first_t else f"at t = {last_t * 1e-6:.3f} s"
                if busy and bound == stall_s and now - moved_at <= max(BUSY_STALL_S, stall_s):
                    if not warned:
                        warned = True
                        print(f"heli-sitl: simulated time stands still {at} for {now - moved_at:.1f} s, but "
                              f"{seen}: an overloaded machine, waiting up to {BUSY_STALL_S:.0f} s",
                              file=sys.stderr)  # fmt: skip
                    continue
                states = ", ".join(f"{c.name} {process_state(c.proc.pid) or '?'}" for c in children)
                for child in pair:
                    child.dump_stacks()
                time.sleep(STACKS_WAIT_S)
                raise ChildFailed(f"simulator: no simulated-time progress for {now - moved_at:.1f} s, {at}; {seen} "
                                  f"(process states: {states}; their Python stacks above)")  # fmt: skip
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
