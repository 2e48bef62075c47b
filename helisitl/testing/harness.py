"""Runs for tests: processes on an isolated bus, a flying vehicle, and the assertions users write about them.
The pytest plugin (:mod:`helisitl.testing.plugin`) wraps these in fixtures; they work without pytest too.

    Sitl        one isolated bus (unique run id, free port) and processes started on it by hand
    HeliRun     recorder, autopilot and simulator as real processes, brought up as ``heli-sitl run``
                brings them up (the same run plan and supervisor: :mod:`helisitl.run.plan`,
                :mod:`helisitl.run.supervisor`), flying; a connected gcs.Vehicle, the log path, the helpers
    plan_of     the run plan of a test's options (HeliRun's, and each vehicle's of a
                :class:`~helisitl.testing.fleet.HeliFleet`); log_metrics, the metrics of a run's log so far

Every process is started through :mod:`helisitl.run.guard` in a process group of its own: the
teardown stops it (SIGINT first, so the recorder finishes its log), kills its group if it does
not stop, and the kernel kills it if the test process dies without a teardown. A child of a HeliRun
that exits or is stopped (SIGSTOP, for the launcher's ``STOPPED_S``) fails the next wait of the test,
naming it. All times are simulated seconds, from the simulator's own SYSTEM_TIME only (gcs.Vehicle:
any other SYSTEM_TIME is ignored, and counted in the failure report).
"""

from __future__ import annotations

import signal
import subprocess
import time
import uuid
from collections import deque
from pathlib import Path

from gcs import TimedOut, Vehicle
from gcs.transport import BusTransport
from helisitl.protocol.constants import EXIT_LOST, GCS_COMPID, GCS_SYSID, MAV_MODE_FLAG_SAFETY_ARMED, MODE_NAMES
from helisitl.run.bringup import bring_up_vehicle, start_simulator
from helisitl.run.plan import SIMULATOR, RunPlan, member_args, plan_run, run_metadata
from helisitl.run.supervisor import STOP_S, ChildFailed, Supervisor, kill_group, spawn
from helisitl.transport import bus as busmod

from .clients import free_udp_port
from .options import DEG, QUANTITIES, Options, bounds_of, fault_args

HUB_NAME = "pytest"  # the bus name of the test process; the recorder finishes its file when it leaves
STOP_TIMEOUT_S = STOP_S  # wall seconds a process gets to stop on SIGINT before its group is killed
WATCH_S = 0.1  # wall seconds between two looks at the children while a test waits (as the launcher's)
CLOCK_UP_S = 120.0  # wall seconds the simulator's first SYSTEM_TIME may take (imports, compiled code caches)


class Sitl:
    """One isolated run: a run id no other test uses, a free TCP port for its hub, its processes."""

    def __init__(self, tag: str, directory: Path | None = None):
        safe = "".join(c if c.isalnum() or c in "-_" else "-" for c in tag)[-16:].strip("-_") or "test"
        self.run_id = f"{safe}-{uuid.uuid4().hex[:8]}"
        self.port = busmod.free_tcp_port()
        self.directory = directory
        self.procs: list[subprocess.Popen] = []
        self.names: dict[int, str] = {}

    @staticmethod
    def free_udp_port() -> int:
        return free_udp_port()

    @property
    def member(self) -> list[str]:
        """The bus arguments of a process that joins this run's hub."""
        return busmod.BusConfig.member(self.port).to_args()

    def bus(self, sysid: int = GCS_SYSID, compid: int = GCS_COMPID, name: str = "test") -> busmod.Bus:
        """The hub of this run (a context manager): open it before the processes start."""
        return busmod.Bus(self.run_id, sysid, compid, name, busmod.BusConfig.hub(self.port))

    def start(self, module: str, *args: str, capture: bool = False, name: str | None = None,
              command: tuple[str, ...] = ()) -> subprocess.Popen:  # fmt: skip
        """``python -m module [command] --run-id RUN ... (member of the hub) args`` in its own process
        group, killed at teardown and with this process. ``capture``: stdout/stderr as pipes; else,
        with a ``directory``, into ``directory/NAME.out``."""
        name = name or module.rsplit(".", 1)[-1]
        out = subprocess.PIPE if capture else None
        if out is None and self.directory is not None:
            self.directory.mkdir(parents=True, exist_ok=True)
            out = open(self.directory / f"{name}.out", "w")  # noqa: SIM115 - the child holds it
        try:
            proc = spawn([module, *command, *member_args(self.run_id, self.port), *args], stdout=out,
                         stderr=subprocess.STDOUT if out is not None and not capture else out, text=True)  # fmt: skip
        finally:
            if out not in (None, subprocess.PIPE):
                out.close()
        self.procs.append(proc)
        self.names[proc.pid] = name
        return proc

    def output_tail(self, name: str, lines: int = 8) -> list[str]:
        if self.directory is None:
            return []
        try:
            return (self.directory / f"{name}.out").read_text(errors="replace").splitlines()[-lines:]
        except OSError:
            return []

    def stop(self, proc: subprocess.Popen, timeout: float = STOP_TIMEOUT_S) -> int:
        """SIGINT (a clean exit: the recorder finishes its file), then SIGKILL to its whole group."""
        if proc.poll() is None:
            try:
                proc.send_signal(signal.SIGINT)
                proc.wait(timeout)
            except subprocess.TimeoutExpired:
                pass
        kill_group(proc)
        return proc.returncode

    def close(self) -> None:
        for proc in self.procs:
            kill_group(proc)
            for stream in (proc.stdout, proc.stderr):
                if stream is not None:
                    stream.close()


class TracedVehicle(Vehicle):
    """A gcs.Vehicle that keeps a tail of telemetry lines and STATUSTEXTs (with their simulated time)
    for the failure report."""

    def __init__(self, *args, tail: int = 400, **kw):
        super().__init__(*args, **kw)
        self.telemetry_tail: deque[str] = deque(maxlen=tail)
        self.status_tail: deque[str] = deque(maxlen=100)

    def _note(self, msg) -> None:
        super()._note(msg)
        if not self.from_vehicle(msg):
            return
        kind = msg.get_type()
        if kind == "LOCAL_POSITION_NED":
            self.telemetry_tail.append(self._line(msg))
        elif kind == "STATUSTEXT":
            self.status_tail.append(f"[t={_fmt_t(self.time())}] {msg.text}")

    def _line(self, pos) -> str:
        text = f"t={pos.time_boot_ms / 1000:.2f}s pos=({pos.x:.2f},{pos.y:.2f},{pos.z:.2f})"
        text += f" vel=({pos.vx:.2f},{pos.vy:.2f},{pos.vz:.2f})"
        att = self.last.get("ATTITUDE")
        if att is not None:
            text += f" att=({att.roll * DEG:.1f},{att.pitch * DEG:.1f},{att.yaw * DEG:.1f})deg"
        beat = self.last.get("HEARTBEAT")
        if beat is not None:
            armed = " armed" if beat.base_mode & MAV_MODE_FLAG_SAFETY_ARMED else ""
            text += f" mode={MODE_NAMES.get(beat.custom_mode, beat.custom_mode)}{armed}"
        return text


def plan_of(o: Options, sc, run_id: str, port: int, log: Path, *, seed_offset: int = 0, sim_args=(),
              autopilot_args=(), vehicles: tuple[int, ...] | None = None) -> RunPlan:  # fmt: skip
    """The launcher's run plan of these options, with the test process's hub and the test's extra arguments
    (``sim_args``, ``autopilot_args``: more of them, e.g. a vehicle's ``--sysid``; ``seed_offset``: added to the
    seed)."""
    seed = (sc.seed if o.seed is None else o.seed) + seed_offset
    meta = run_metadata(sc, o.scenario, seed=seed, duration=o.duration, speed=o.speed,
                        controller=o.controller or "default", source="pytest")  # fmt: skip
    # "proposed" names no choice here, as in the in-process Flight: the scenario's own controller flies
    chosen = None if o.controller in (None, "proposed") else o.controller
    return plan_run(sc, o.scenario, run_id=run_id, port=port, log=log, duration=o.duration, seed=seed, speed=o.speed,
                    controller=chosen, metadata=meta, hub_name=HUB_NAME,
                    sim_args=(*fault_args(o.faults), *o.extra_sim_args, *sim_args),
                    autopilot_args=(*o.extra_autopilot_args, *autopilot_args), vehicles=vehicles)  # fmt: skip


def _fmt_t(t) -> str:
    return "?" if t is None else f"{t:.2f}s"


class RunFailed(ChildFailed):
    """A process of the run exited, is stopped, or did not come up (with the end of its output)."""


class HeliRun(Sitl):
    """Recorder, autopilot and simulator as separate processes on this run's bus, flying.

    ``vehicle`` (a connected gcs.Vehicle, waits in simulated time), ``log_path`` (the recorder's
    MCAP file), ``run_id``; helpers ``fly_until``, ``hold_within``, ``reached``, ``metrics``."""

    def __init__(self, tag: str, directory: Path, options: Options):
        super().__init__(tag, directory)
        from helisitl.run import scenario as scenario_mod

        self.options = options
        self.scenario = scenario_mod.load(options.scenario)
        self.log_path = directory / "run.mcap"
        self.vehicle: TracedVehicle | None = None
        self.supervisor = Supervisor(directory)
        self._bus = None
        self._looked = 0.0
        self.stopped = False

    @property
    def children(self) -> dict[str, subprocess.Popen]:
        """The run's processes by name (recorder, autopilot, simulator), as started."""
        return {name: child.proc for name, child in self.supervisor.children.items()}

    def plan(self) -> RunPlan:
        """The run plan of these options: the launcher's, with this process's hub and the test's extra arguments."""
        return plan_of(self.options, self.scenario, self.run_id, self.port, self.log_path)

    # -- life cycle -------------------------------------------------------------------------
    def open(self) -> HeliRun:
        plan = self.plan()
        self._bus = self.bus(name=HUB_NAME)
        self._bus.__enter__()
        self.vehicle = TracedVehicle(BusTransport(self._bus, extra=("HELI_CTRL_POS",)), wall_factor=6.0,
                                     wall_grace=30.0)  # fmt: skip
        try:
            bring_up_vehicle(plan, self.supervisor, self._bus, self.vehicle, self.scenario, fly=self.options.fly)
            start_simulator(plan, self.supervisor)
        except ChildFailed as exc:
            raise self._failed(exc) from None
        self._wait_wall(lambda: self.vehicle.time() is not None, "the simulated clock", CLOCK_UP_S)
        return self

    def _wait_wall(self, predicate, what: str, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.vehicle is not None:
                self.vehicle.pump()
            if predicate():
                return
            self.check()
            time.sleep(0.02)
        raise RunFailed(f"no {what} within {timeout:g} s of wall time")

    def _failed(self, exc: ChildFailed) -> RunFailed:
        text = str(exc)
        for child in self.supervisor.children.values():
            tail = child.output_tail()
            if text.startswith(child.name) and tail:
                text += ":\n    " + "\n    ".join(tail)
        return RunFailed(text)

    def check(self) -> None:
        """Raise RunFailed if a process of the run has exited (the simulator may finish: 0 or lost) or has
        been stopped (SIGSTOP) for the supervisor's ``STOPPED_S``."""
        self._looked = time.monotonic()
        try:
            self.supervisor.check(self._looked)
        except ChildFailed as exc:
            raise self._failed(exc) from None

    def _watch(self) -> None:
        """:meth:`check`, at most every :data:`WATCH_S`: a wait's loop spins faster than the children need
        looking at, and each look costs the lockstep pair a share of the CPUs."""
        if time.monotonic() - self._looked >= WATCH_S:
            self.check()

    def close(self) -> None:
        """Stop the processes (simulator, autopilot, recorder: the log is finished), always."""
        if self.stopped:
            return
        self.stopped = True
        try:
            # the processes first: nothing of this process (a bus call Ctrl-C interrupted) can keep them alive
            self.supervisor.stop_in_reverse(STOP_TIMEOUT_S)
            if self.vehicle is not None:
                self.vehicle.close()
        finally:
            super().close()
            if self._bus is not None:
                self._bus.__exit__(None, None, None)

    # -- helpers ----------------------------------------------------------------------------
    def time(self) -> float | None:
        return self.vehicle.time()

    def fly_until(self, t_sim: float, timeout_sim: float | None = None) -> None:
        """Wait until simulated time ``t_sim``; RunFailed as soon as a process of the run exits or is stopped."""
        v = self.vehicle
        limit = timeout_sim if timeout_sim is not None else max(t_sim - (v.time() or 0.0), 0.0) + 10.0

        def reached(x) -> bool:
            self._watch()
            return x.time() is not None and x.time() >= t_sim

        v.wait_until(reached, limit, f"simulated time {t_sim:g} s")

    def hold_within(self, seconds: float, **bounds) -> None:
        """Fail unless every telemetry sample of the next ``seconds`` simulated seconds is inside
        ``bounds`` (``Z=(-10.5, -9.5)``, ``phi=(-2, 2)``: m, m/s, degrees; X Y Z vx vy vz phi theta psi)."""
        wanted = bounds_of(bounds)
        v = self.vehicle
        v.wait_until(lambda x: x.time() is not None, 10.0, "simulated clock")
        start = v.time()
        end = start + seconds
        seen = dict.fromkeys(wanted, 0)
        wall_limit = time.monotonic() + v.wall_factor * seconds + v.wall_grace
        while True:
            for msg in v.pump():
                if v.from_vehicle(msg) and msg.get_type() in ("LOCAL_POSITION_NED", "ATTITUDE"):
                    _assert_inside(msg, wanted, seen, start, end, seconds)
            if v.time() >= end:
                break
            if time.monotonic() > wall_limit:
                raise TimedOut(f"hold_within: simulated time stopped at t={_fmt_t(v.time())} (wanted {end:.2f} s)")
            self._watch()
            time.sleep(0.005)
        missing = [n for n, count in seen.items() if count == 0]
        if missing:
            raise AssertionError(f"no telemetry of {', '.join(missing)} between t={start:.2f} and {end:.2f} s")

    def reached(self, seq: int, timeout_sim: float = 60.0) -> float:
        """Wait until mission item ``seq`` is reached; its simulated time. Fails with where the vehicle is."""
        try:
            self.vehicle.mission.wait_reached(seq, timeout_sim)
        except TimedOut as exc:
            where = self.vehicle.telemetry_tail[-1] if self.vehicle.telemetry_tail else "no telemetry"
            raise AssertionError(f"mission item {seq} not reached: {exc}; last: {where}") from None
        return self.vehicle.time()

    def metrics(self) -> dict:
        """The metrics contract (helisitl.analysis.metrics) of the run so far, from the recorder's log up to
        its last complete chunk (the recorder flushes about once a wall second)."""
        return log_metrics(self.log_path, self.scenario, self.children[SIMULATOR].poll() == EXIT_LOST)

    def report(self, lines: int = 15) -> str:
        """What a failure report shows: the log, the processes, the telemetry tail, the STATUSTEXTs."""
        out = [f"run id: {self.run_id}", f"log: {self.log_path}", f"options: {self.options}"]
        status = ", ".join(f"{n} {c.status()}" for n, c in self.supervisor.children.items())
        out.append(f"processes: {status}")
        v = self.vehicle
        if v is not None:
            if not self.stopped:
                try:
                    v.pump()
                except Exception:  # noqa: BLE001 - the report must not fail
                    pass
            out.append(f"last telemetry (simulated time {_fmt_t(v.time())}, the simulator's clock):")
            if v.ignored_clock:
                out.append(f"SYSTEM_TIME not from the simulator, ignored: {v.ignored_clock}")
            out += ["  " + line for line in list(v.telemetry_tail)[-lines:]] or ["  (none)"]
            out.append("last STATUSTEXT:")
            out += ["  " + line for line in list(v.status_tail)[-lines:]] or ["  (none)"]
        for name, child in self.supervisor.children.items():
            if child.poll() not in (None, 0, -2, 130, -9):
                out.append(f"{name} output (last lines):")
                out += ["  " + line for line in child.output_tail()]
        return "\n".join(out)


def log_metrics(log_path: Path, sc, lost: bool, sysid: int | None = None) -> dict:
    """The metrics contract of a run's log so far (``sysid``: that vehicle's channels), up to its last complete
    chunk; the first chunk waited for up to 10 wall seconds."""
    from helisitl.analysis import metrics as metrics_mod
    from helisitl.logs.logseries import series_from_log

    deadline = time.monotonic() + 10.0
    while True:  # the first chunk may not be on disk yet
        try:
            series = series_from_log(log_path, sc.gains.thrust_fullscale, sc.gains.torque_fullscale,
                                     sc.control_dt_us * 1e-6, sysid=sysid)  # fmt: skip
            if len(series["t"]):
                break
        except Exception:  # noqa: BLE001 - a log without a complete chunk yet
            if time.monotonic() > deadline:
                raise
        if time.monotonic() > deadline:
            raise RunFailed(f"no complete chunk with the run's channels in {log_path} after 10 s")
        time.sleep(0.5)
    series["lost"] = lost
    return metrics_mod.compute(series)


def _assert_inside(msg, wanted: dict, seen: dict, start: float, end: float, seconds: float) -> None:
    """AssertionError when a telemetry sample between ``start`` and ``end`` is outside its bound."""
    t = msg.time_boot_ms / 1000
    if not start <= t <= end:
        return
    for name, (lo, hi) in wanted.items():
        kind, attr, scale = QUANTITIES[name]
        if kind != msg.get_type():
            continue
        value = getattr(msg, attr) * scale
        seen[name] += 1
        if not lo <= value <= hi:
            raise AssertionError(f"{name} = {value:.3f} outside [{lo:g}, {hi:g}] at t={t:.2f} s "
                                 f"(held from t={start:.2f} s for {t - start:.2f} of {seconds:g} s)")  # fmt: skip
