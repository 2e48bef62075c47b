"""``heli-sitl run`` as separate processes: recorder, autopilot and simulator on the embedded bus.

    launcher (bus hub, ground-station link) ── heli-log record ── heli-autopilot ── heli-sim

The launcher listens on one free loopback port and the children connect to it (zenoh
gossip then links them directly; no router). It waits for the recorder's liveliness and
the autopilot's HEARTBEAT, loads the scenario into the autopilot over MAVLink (boundaries
and trajectory as HELI_BOUNDARY / HELI_TRAJECTORY, each acknowledged: the path a mission
script takes), arms, switches to trajectory, then starts the simulator and shows a progress
bar in simulated time with the live real-time factor (the simulator's NAMED_VALUE_FLOAT
``rtf``). When the simulator finishes, autopilot and recorder are stopped with SIGINT (the log
is finished properly) and the metrics are computed from the log, in a short-lived child
(:mod:`helisitl.logs.logscore`: the scoring's memory grows with the run's length and must not stay
this process's). Ctrl-C stops every child and
still leaves a valid log.

The children, their arguments and the bring-up order are the run's plan (:mod:`.plan`, :mod:`.bringup`),
the test harness's too. Supervision: every child runs in a process group of its own through
:mod:`helisitl.run.guard` (the kernel kills it if the launcher dies, however it dies); the supervisor
(:mod:`.supervisor`) fails the run and names the child when one exits (its status), is stopped (SIGSTOP:
seen in /proc for :data:`STOPPED_S`) or, once the flight has started, when simulated time does not advance for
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

A fleet in one world (``vehicles``, :mod:`simulator.world`): one recorder, one autopilot per vehicle (system ids
from :func:`helisitl.core.fleet.fleet_of`, each loaded with its scenario moved by its offset), one simulator
stepping them all; the clock and the real-time factor are the world's (read from the first vehicle's keys), the
bridges serve every vehicle, and each vehicle is scored from its own channels.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import signal
import sys
import time
import uuid
from pathlib import Path

from helisitl.logs.parts import parse_split, part_path, set_folder
from helisitl.logs.recorder import VEHICLE_SYSID
from helisitl.protocol.constants import (
    EXIT_LOG_WRITE,
    EXIT_LOST,
    GCS_COMPID,
    GCS_SYSID,
    SIM_COMPID,
    SYSTEM_TIME_PERIOD_US,
)
from helisitl.transport import bus as busmod

from . import placement
from .bringup import bring_up_fleet, bring_up_vehicle, load_scenario, start_simulator  # noqa: F401 - load_scenario
from .bringup import wait_for_recorder as _wait_for_recorder  # noqa: F401 - the name tests use
from .plan import LIVE, in_lockstep, plan_run, run_metadata
from .supervisor import (  # noqa: F401
    STOP_S,
    STOPPED_S,
    Child,
    ChildFailed,
    Supervisor,
    proc_stat,
    process_state,
    stop_all,  # noqa: F401 - for users of the launcher's old names
)

NO_PROGRESS_S = 2.0  # simulated time standing still this long (wall), the pair idle, fails the run
BUSY_STALL_S = 30.0  # ... and this long while the pair is busy or waiting for a CPU (an overloaded machine)
BUSY_SHARE = 0.25  # the pair is busy when it ran, or was runnable, this share of the stalled time
STACKS_WAIT_S = 0.5  # wall seconds the stalled pair gets to print its stacks (SIGUSR1) before the stop
START_S = 120.0  # the simulator's first SYSTEM_TIME may take this long (imports, compiled code caches)
TERM_GRACE_S = 3.0  # wall seconds the children get after the launcher's own SIGTERM, before their groups are killed
END_TOLERANCE_S = 0.1  # a complete log reaches the simulator's end within this (simulated s)
PROGRESS_POLL_S = 0.1  # wall seconds between the progress loop's looks at the clock and the children
# runs longer than this (simulated s) are logged as a split log by default (~360 MB a part for a hover);
# --log-split none keeps one file
LONG_RUN_S, LONG_RUN_SPLIT = 3600.0, "1800s"

LAUNCHER_SYSID, LAUNCHER_COMPID = GCS_SYSID, GCS_COMPID  # the launcher speaks as a ground station
HUB_NAME = "launcher"  # the launcher's bus name: the recorder finishes its log when it leaves


class Terminated(KeyboardInterrupt):
    """SIGTERM to the launcher: stop like Ctrl-C, within :data:`TERM_GRACE_S`."""


def _on_sigterm(signum, frame):
    raise Terminated()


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


def log_split_for(duration: float, log_split: str | None) -> str | None:
    """The split of a run's log: the one asked for, :data:`LONG_RUN_SPLIT` for a run over :data:`LONG_RUN_S`
    when none was, None (one file) for ``"none"``."""
    if log_split is None and duration > LONG_RUN_S:
        return LONG_RUN_SPLIT
    return None if log_split == "none" else log_split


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
    log_split: str | None = None,
    on_log_error: str = "stop",
    line: str = "auto",
    udp_per_vehicle: str | None = None,
    vehicles: int | None = None,
) -> tuple[dict | None, Path, dict]:
    """Fly ``sc`` as separate processes; returns (metrics, log path, pacing: the simulator's achieved
    real-time factor ``rtf`` and its count of ``held`` commands, None if it never reported, and
    ``ignored_clock``: the SYSTEM_TIMEs not from the simulator, see :class:`gcs.transport.SimulatorClock`).
    ``udp_key``: MAVLink 2 signing key of the UDP bridge (None: unsigned); ``stall_s``: wall seconds
    without simulated-time progress that fail the run; ``bus_signing``: every frame on the bus signed with
    a key drawn for this run (handed to the children in their environment); ``pin``: the simulator and
    the autopilot on one CPU, the recorder and this process on the others (:mod:`.placement`; nothing
    pinned with fewer than two CPUs or none free); ``live``: the arguments of a ``heli-gcs live`` child
    (``--live [HOST:]PORT`` ...), started before the simulator; ``log_split``: the log as a folder of parts
    (``SIZE_MB``/``DURATION_S``, :mod:`helisitl.logs.parts`; the returned path is the folder; runs longer than
    :data:`LONG_RUN_S` are split by :data:`LONG_RUN_SPLIT` unless it is ``"none"``); ``on_log_error``:
    ``"continue"`` flies on when the recorder cannot write the log (exit EXIT_LOG_WRITE) and returns no
    metrics, the pacing's ``log_error`` saying where the log stopped and why; ``line``: the pair's lockstep
    line (``--line``: auto, local, zenoh; the one used comes back as ``pace["line"]``); ``udp_per_vehicle``: the
    base URL of one bridge port per vehicle (PX4's 14540 + i, :func:`~helisitl.transport.bridges.open_bridges`);
    ``vehicles``: a fleet in one world (``--vehicles N``, or the scenario's ``[[fleet.vehicle]]`` tables:
    :mod:`helisitl.core.fleet`): the metrics are then {sysid: metrics} and ``pace["fleet"]`` the world's figures.
    Raises ChildFailed naming what failed, ValueError (before any child starts) for a fleet that cannot fly."""
    from helisitl.core import fleet as fleet_mod

    specs = fleet_mod.fleet_of(sc, vehicles)
    world = None if fleet_mod.is_plain(specs) else specs
    scenarios = {s.sysid: fleet_mod.for_vehicle(sc, s) for s in specs}  # (a bad offset fails here, nothing started)

    run_id = f"{sc.name}-{uuid.uuid4().hex[:8]}"
    log = Path(log_path) if log_path else Path("logs") / f"{run_id}.mcap"
    log_split = log_split_for(duration, log_split)
    if log_split is not None:
        try:
            parse_split(log_split)
        except ValueError as exc:
            raise ChildFailed(f"--log-split: {exc}") from None
        check_log_path(part_path(log, 0))
    else:
        check_log_path(log)
    meta = run_metadata(sc, scenario_arg, seed=seed, duration=duration, speed=speed,
                        controller=controller or sc.controller_name, lockstep_line=line)  # fmt: skip
    if world is not None:
        meta["vehicles"] = ",".join(str(s.sysid) for s in world)
    cpus = placement.reserve() if pin else None
    if cpus is not None:
        meta["cpus"] = cpus.describe()
        own = os.sched_getaffinity(0)
        os.sched_setaffinity(0, cpus.others)  # this thread, and the bus's threads it is about to start
    bus_key = os.urandom(32) if bus_signing else None
    env = {busmod.SIGNING_KEY_ENV: bus_key.hex()} if bus_key is not None else {}
    plan = plan_run(sc, scenario_arg, run_id=run_id, port=busmod.free_tcp_port(), log=log, duration=duration,
                    seed=seed, speed=speed, controller=controller, metadata=meta, hub_name=HUB_NAME,
                    deadline_ms=deadline_ms, env=env, pair_env=cpus.env(True) if cpus else None,
                    others_env=cpus.env(False) if cpus else None, live=tuple(live) if live else None,
                    log_split=log_split, line=line,
                    vehicles=tuple(s.sysid for s in world) if world else None)  # fmt: skip
    previous = signal.signal(signal.SIGTERM, _on_sigterm) if _main_thread() else None
    try:
        return _fly(sc, plan, quiet=quiet, udp=(udp, udp_per_vehicle), udp_all=udp_all, udp_key=udp_key,
                    stall_s=stall_s, bus_key=bus_key, duration=duration, log=set_folder(log) if log_split else log,
                    log_error_continue=on_log_error == "continue", scenarios=scenarios if world else None)  # fmt: skip
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
        if cpus is not None:
            os.sched_setaffinity(0, own)
            cpus.release()


def _main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


def _fly(sc, plan, *, quiet, udp, udp_all, udp_key, stall_s, bus_key, duration, log, log_error_continue=False,
         scenarios=None):  # fmt: skip
    from gcs import Vehicle
    from gcs.transport import BusTransport, SimulatorClock
    from helisitl.logs.logscore import ScoreFailed, score_in_child

    bridge = None
    sim = None
    supervisor = Supervisor()
    if log_error_continue:  # the recorder's end on a disk that refused the log ends no run
        supervisor.finished["recorder"] = (EXIT_LOG_WRITE,)
    config = dataclasses.replace(busmod.BusConfig.hub(plan.port), signing_key=bus_key)
    sysids = list(scenarios) if scenarios else [VEHICLE_SYSID]
    first = sysids[0]  # the world's clock and real-time factor: the same on every vehicle's keys
    with busmod.Bus(plan.run_id, LAUNCHER_SYSID, LAUNCHER_COMPID, HUB_NAME, config) as bus:
        try:
            # the vehicles' subscriptions are closed before the flight: unread, they would block the bus
            with contextlib.ExitStack() as stack:
                if scenarios is None:
                    vehicle = stack.enter_context(Vehicle(BusTransport(bus)))
                    bring_up_vehicle(plan, supervisor, bus, vehicle, sc)
                else:
                    fleet = {k: stack.enter_context(Vehicle(BusTransport(bus, k), k)) for k in sysids}
                    bring_up_fleet(plan, supervisor, bus, fleet, scenarios)
            if any(udp):  # (the one port, the per-vehicle ports' base)
                from helisitl.transport.bridges import open_bridges

                bridge = open_bridges(bus, *udp, tuple(sysids), everything=udp_all, key=udp_key)
            if any(spec.name == LIVE for spec in plan.children):  # one more ground-side reader, off the pair's CPU
                supervisor.start(plan.child(LIVE))
            clock = SimulatorClock(bus, first) if len(sysids) == 1 else WorldClock(bus, sysids)
            rates = bus.subscribe(f"{first}/{SIM_COMPID}/mav/NAMED_VALUE_FLOAT", capacity=64, lossy=True)
            held = bus.subscribe(f"{first}/{SIM_COMPID}/mav/NAMED_VALUE_INT", capacity=64, lossy=True)
            sim = start_simulator(plan, supervisor)
            try:
                pacing = _progress(sim, clock, rates, supervisor, duration, quiet, stall_s)
            finally:
                clock.close()
                if clock.ignored:
                    print(f"heli-sitl: ignored {clock.ignored} SYSTEM_TIME not from the simulator (key "
                          f"{first}/{SIM_COMPID}): they moved no clock", file=sys.stderr)  # fmt: skip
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
            supervisor.stop_all(TERM_GRACE_S)
            raise
        finally:
            if bridge is not None:
                bridge.close()
            supervisor.stop_in_reverse()
    recorder_status = supervisor.children["recorder"].proc.returncode
    pace = {"rtf": pacing.get("rtf_run"), "held": pacing.get("held"), "ignored_clock": pacing["ignored_clock"],
            "line": {1: "local", 0: "zenoh"}.get(pacing.get("line_local"))}  # fmt: skip
    if log_error_continue and recorder_status == EXIT_LOG_WRITE:
        pace["log_error"] = log_stopped(log, duration if sim.proc.returncode == 0 else None)
        print(f"heli-sitl: {pace['log_error']}", file=sys.stderr)
        return None, log, pace
    check_log(log, duration if sim.proc.returncode == 0 else None, recorder_status)
    lost = sim.proc.returncode == EXIT_LOST
    try:  # in a child: the scoring's memory grows with the run and would stay this process's (logscore)
        scales = (sc.gains.thrust_fullscale, sc.gains.torque_fullscale, sc.control_dt_us * 1e-6)
        if scenarios is None:
            scores = score_in_child(log, *scales, lost=lost)
        else:  # each vehicle from its own channels; a world that lost one stopped them all (heli-sim names it)
            scores = {k: score_in_child(log, *scales, lost=lost, sysid=k) for k in sysids}
    except ScoreFailed as exc:
        raise ChildFailed(str(exc)) from None
    if scenarios is not None:
        pace["fleet"] = fleet_figures(len(sysids), pace["rtf"], duration if not lost else None, sc.control_rate_hz)
    return scores, log, pace


def fleet_figures(n: int, rtf: float | None, flown_s: float | None, rate_hz: float) -> dict:
    """The fleet's summary: vehicles, the world's real-time factor, vehicle-seconds per wall second, frames."""
    return {"vehicles": n, "rtf": rtf, "vehicle_s_per_wall_s": None if rtf is None else round(n * rtf, 3),
            "frames": None if flown_s is None else int(round(flown_s * rate_hz))}  # fmt: skip


class WorldClock:
    """A world's clock: its first vehicle's SYSTEM_TIMEs (:class:`gcs.transport.SimulatorClock`); those of the
    world's other vehicles (the same clock) are neither decoded nor counted as ignored."""

    def __init__(self, bus, sysids: list[int]):
        from gcs.transport import SimulatorClock

        self._clock = SimulatorClock(bus, sysids[0])
        self._world = {(k, SIM_COMPID) for k in sysids[1:]}
        self.ignored = 0

    def drain(self) -> list:
        clock, out = self._clock, []
        for f in iter(clock._frames.try_recv, None):
            ids = (f.sysid, f.compid)
            if ids == clock.key:
                if (msg := clock._decoder.decode(f.frame)) is not None:
                    out.append(msg)
            elif ids not in self._world:
                self.ignored += 1
        return out

    def close(self) -> None:
        self._clock.close()


def log_stopped(log: Path, flown_s: float | None) -> str:
    """The summary of a run flown on without its log: where the log stops and why."""
    from helisitl.logs import logread

    try:
        span = logread.read(log, lambda _topic: False).time_range_ns()  # the channels' times, nothing decoded
        where = f"at {span[1] * 1e-9:.3f} s of simulated time" if span else "before its first frame"
    except logread.LogError as exc:
        where = f"unreadable ({exc})"
    flown = f"the run flew its {flown_s:g} s on without it" if flown_s is not None else "the run flew on without it"
    return (f"the log stopped {where}: the recorder could not write it (a full or failing disk: its message above, "
            f"exit {EXIT_LOG_WRITE}); {flown}, no metrics. The parts written are readable; `heli-log recover` "
            f"repairs the last")  # fmt: skip


def _cpu_ticks(pid: int) -> int:
    """User + system CPU time of a process in clock ticks (/proc); 0 if unknown."""
    fields = proc_stat(pid)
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


def _progress(sim: Child, clock, rates, supervisor: Supervisor, duration: float, quiet: bool, stall_s: float) -> dict:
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
    children = list(supervisor.children.values())
    pair = [c for c in children if in_lockstep(c.name)]
    watch, warned = StallWatch([c.proc.pid for c in pair]), False
    try:
        while sim.proc.poll() is None:
            now = time.monotonic()
            supervisor.check(now, skip=sim)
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
