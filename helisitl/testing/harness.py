"""Runs for tests: processes on an isolated bus, a flying vehicle, an in-process flight, and the
assertions users write about them. The pytest plugin (:mod:`helisitl.run.pytest_plugin`) wraps
these in fixtures; they work without pytest too.

    Sitl        one isolated bus (unique run id, free port) and processes started on it by hand
    HeliRun     recorder, autopilot and simulator as real processes, the scenario loaded over
                MAVLink, armed, flying; a connected gcs.Vehicle, the log path, the helpers
    Flight      an in-process run (the same cores, no processes) with the same helpers on its arrays

Every process is started through :mod:`helisitl.run.guard` in a process group of its own: the
teardown stops it (SIGINT first, so the recorder finishes its log), kills its group if it does
not stop, and the kernel kills it if the test process dies without a teardown.
All times are simulated seconds, from the simulator's own SYSTEM_TIME only (gcs.Vehicle: any other
SYSTEM_TIME is ignored, and counted in the failure report).
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
import uuid
from collections import deque
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from gcs import TimedOut, Vehicle
from gcs.transport import BusTransport
from helisitl.protocol.constants import GCS_COMPID, GCS_SYSID, MAV_MODE_FLAG_SAFETY_ARMED, MODE_NAMES
from helisitl.transport import bus as busmod

from . import metrics as metrics_mod
from .guard import PARENT_ENV

DEG = 180.0 / math.pi
EXIT_LOST = 4  # heli-sim's exit status for a lost vehicle (simulator.process.EXIT_LOST)
HUB_NAME = "pytest"  # the bus name of the test process; the recorder finishes its file when it leaves
STOP_TIMEOUT_S = 15.0  # wall seconds a process gets to stop on SIGINT before its group is killed

# quantity -> (message, field, scale to the unit of the bounds: m, m/s, degrees)
QUANTITIES = {
    "X": ("LOCAL_POSITION_NED", "x", 1.0), "Y": ("LOCAL_POSITION_NED", "y", 1.0),
    "Z": ("LOCAL_POSITION_NED", "z", 1.0), "vx": ("LOCAL_POSITION_NED", "vx", 1.0),
    "vy": ("LOCAL_POSITION_NED", "vy", 1.0), "vz": ("LOCAL_POSITION_NED", "vz", 1.0),
    "phi": ("ATTITUDE", "roll", DEG), "theta": ("ATTITUDE", "pitch", DEG), "psi": ("ATTITUDE", "yaw", DEG),
}  # fmt: skip
ALIASES = {"roll": "phi", "pitch": "theta", "yaw": "psi"}
# the same quantities in the in-process arrays: (array, column, scale)
_STATE_COLUMNS = {"X": 0, "Y": 1, "Z": 2, "vx": 3, "vy": 4, "vz": 5, "phi": 6, "theta": 7, "psi": 8}


def free_udp_port() -> int:
    """A loopback UDP port free now (for a bridge's ``udpin:127.0.0.1:PORT``)."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def interrupt(proc: subprocess.Popen, timeout: float = 60.0) -> None:
    """Stop a ``heli-sitl run`` started as a subprocess as Ctrl-C does (the launcher stops its children and
    finishes the log); killed if it has not ended within ``timeout`` wall seconds."""
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def wait_udp_flying(port: int, t_sim: float, timeout: float = 120.0) -> None:
    """Until the vehicle behind the UDP bridge at ``port`` has flown to simulated time ``t_sim`` (a probe of
    its own, system 254, reads ATTITUDE); AssertionError after ``timeout`` wall seconds."""
    from helisitl.protocol import dialect
    from helisitl.protocol.constants import MAV_AUTOPILOT_INVALID

    probe = dialect.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=254, source_component=190)
    try:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            probe.mav.heartbeat_send(dialect.load().MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0, 0)
            msg = probe.recv_match(type="ATTITUDE", blocking=True, timeout=0.5)
            if msg is not None and msg.time_boot_ms >= t_sim * 1000:
                return
        raise AssertionError(f"the vehicle did not fly to t = {t_sim} s within {timeout} s")
    finally:
        probe.close()


def quantity(name: str) -> str:
    key = ALIASES.get(name.lower(), name)
    for known in QUANTITIES:
        if known.lower() == key.lower():
            return known
    raise ValueError(f"unknown quantity {name!r} (known: {', '.join(QUANTITIES)}, roll, pitch, yaw)")


def _bounds(bounds: dict) -> dict[str, tuple[float, float]]:
    if not bounds:
        raise ValueError("give at least one bound, e.g. Z=(-10.5, -9.5)")
    out = {}
    for name, pair in bounds.items():
        lo, hi = (float(v) for v in pair)
        if not lo <= hi:
            raise ValueError(f"{name}: lower bound {lo} above upper bound {hi}")
        out[quantity(name)] = (lo, hi)
    return out


def controller_names() -> tuple[str, ...]:
    """The controller variants that exist: the registry's names where the autopilot has one, else the
    paper's scheme only."""
    try:
        from autopilot import registry  # the controller registry (issue 14)
    except ImportError:
        return ("proposed",)
    return tuple(registry.NAMES)


def controller_overrides(name: str | None) -> dict:
    """The gain keys a controller name sets, for the in-process run."""
    if name in (None, "proposed"):
        return {}
    from autopilot import registry

    return registry.selectors(name)


@dataclass(frozen=True)
class Options:
    """What a run flies; the plugin fills it from the ini file, the command line and the marker."""

    scenario: str = "hover"
    seed: int | None = None  # None: the scenario's
    speed: float | None = None  # None: lockstep
    controller: str | None = None  # None: the autopilot's default
    duration: float = 600.0  # simulated seconds the simulator runs at most (a test usually stops sooner)
    fly: bool = True  # load the scenario's bounds and trajectory, arm, mode trajectory
    faults: tuple[tuple[str, str], ...] = ()  # (name, value), e.g. ("drop_state", "1.0:1.6")
    extra_sim_args: tuple[str, ...] = field(default=())
    extra_autopilot_args: tuple[str, ...] = field(default=())

    def with_(self, **kw) -> Options:
        return replace(self, **kw)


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
        env = dict(os.environ, **{PARENT_ENV: str(os.getpid())})
        cmd = [sys.executable, "-m", "helisitl.run.guard", module, *command, "--run-id", self.run_id, *self.member,
               *args]  # fmt: skip
        try:
            proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=out,
                                    stderr=subprocess.STDOUT if out is not None and not capture else out,
                                    text=True, start_new_session=True, env=env)  # fmt: skip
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
        _kill_group(proc)
        return proc.returncode

    def close(self) -> None:
        for proc in self.procs:
            _kill_group(proc)
            for stream in (proc.stdout, proc.stderr):
                if stream is not None:
                    stream.close()


def _kill_group(proc: subprocess.Popen) -> None:
    try:
        os.killpg(proc.pid, signal.SIGKILL)  # its group: whatever it started goes too
    except (ProcessLookupError, PermissionError):
        pass
    proc.wait()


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


def _fmt_t(t) -> str:
    return "?" if t is None else f"{t:.2f}s"


class RunFailed(RuntimeError):
    """A process of the run died or did not come up."""


class HeliRun(Sitl):
    """Recorder, autopilot and simulator as separate processes on this run's bus, flying.

    ``vehicle`` (a connected gcs.Vehicle, waits in simulated time), ``log_path`` (the recorder's
    MCAP file), ``run_id``; helpers ``fly_until``, ``hold_within``, ``reached``, ``metrics``."""

    def __init__(self, tag: str, directory: Path, options: Options):
        super().__init__(tag, directory)
        from . import scenario as scenario_mod

        self.options = options
        self.scenario = scenario_mod.load(options.scenario)
        self.log_path = directory / "run.mcap"
        self.vehicle: TracedVehicle | None = None
        self.children: dict[str, subprocess.Popen] = {}
        self._bus = None
        self.stopped = False

    # -- life cycle -------------------------------------------------------------------------
    def open(self) -> HeliRun:
        from helisitl.logs.recorder import collect_run_metadata

        from .launcher import load_scenario

        o, sc = self.options, self.scenario
        seed = sc.seed if o.seed is None else o.seed
        self._bus = self.bus(name=HUB_NAME)
        self._bus.__enter__()
        meta = collect_run_metadata(scenario=o.scenario, seed=seed, duration=o.duration,
                                    mode="lockstep" if o.speed is None else f"speed {o.speed}",
                                    thrust_fullscale=sc.gains.thrust_fullscale,
                                    torque_fullscale=sc.gains.torque_fullscale, dt=sc.control_dt_us * 1e-6,
                                    plant_dt=sc.dt, control_rate_hz=sc.control_rate_hz,
                                    controller=o.controller or "default", source="pytest")  # fmt: skip
        self._child("recorder", "helisitl.logs.logcli", "--out", str(self.log_path), "--meta-json",
                    json.dumps(meta), "--stop-when-gone", HUB_NAME)  # fmt: skip
        if self._bus.wait_for_peer("recorder", timeout=60.0) is None:
            self.check()
            raise RunFailed("the recorder did not join the bus within 60 s")
        ap_args = ["--scenario", o.scenario, *o.extra_autopilot_args]
        if o.controller not in (None, "proposed"):
            ap_args += ["--controller", o.controller]
        self._child("autopilot", "autopilot.process", *ap_args)
        self.vehicle = TracedVehicle(BusTransport(self._bus, extra=("HELI_CTRL_POS",)), wall_factor=6.0,
                                     wall_grace=30.0)  # fmt: skip
        self._wait_wall(lambda: "HEARTBEAT" in self.vehicle.last, "the autopilot's HEARTBEAT", 120.0)
        if o.fly:
            load_scenario(self.vehicle, sc)
            self.vehicle.action.arm()
            self.vehicle.action.set_mode("trajectory")
        sim_args = ["--scenario", o.scenario, "--duration", repr(o.duration), "--seed", str(seed)]
        if o.speed is not None:
            sim_args += ["--speed", repr(o.speed)]
        sim_args += [*fault_args(o.faults), *o.extra_sim_args]
        self._child("simulator", "simulator.process", *sim_args)
        self._wait_wall(lambda: self.vehicle.time() is not None, "the simulated clock", 120.0)
        return self

    def _child(self, name: str, module: str, *args: str) -> None:
        command = ("record",) if name == "recorder" else ()
        self.children[name] = self.start(module, *args, name=name, command=command)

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

    def check(self) -> None:
        """Raise RunFailed if a process of the run has exited (the simulator may finish: 0 or lost)."""
        for name, proc in self.children.items():
            code = proc.poll()
            if code is not None and not (name == "simulator" and code in (0, EXIT_LOST)):
                tail = "\n    ".join(self.output_tail(name))
                raise RunFailed(f"{name} exited with status {code}" + (f":\n    {tail}" if tail else ""))

    def close(self) -> None:
        """Stop the processes (simulator, autopilot, recorder: the log is finished), always."""
        if self.stopped:
            return
        self.stopped = True
        try:
            # the processes first: nothing of this process (a bus call Ctrl-C interrupted) can keep them alive
            for name in ("simulator", "autopilot", "recorder"):
                if name in self.children:
                    self.stop(self.children[name])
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
        """Wait until simulated time ``t_sim``."""
        v = self.vehicle
        limit = timeout_sim if timeout_sim is not None else max(t_sim - (v.time() or 0.0), 0.0) + 10.0
        v.wait_until(lambda x: x.time() is not None and x.time() >= t_sim, limit, f"simulated time {t_sim:g} s")

    def hold_within(self, seconds: float, **bounds) -> None:
        """Fail unless every telemetry sample of the next ``seconds`` simulated seconds is inside
        ``bounds`` (``Z=(-10.5, -9.5)``, ``phi=(-2, 2)``: m, m/s, degrees; X Y Z vx vy vz phi theta psi)."""
        wanted = _bounds(bounds)
        v = self.vehicle
        v.wait_until(lambda x: x.time() is not None, 10.0, "simulated clock")
        start = v.time()
        end = start + seconds
        seen = dict.fromkeys(wanted, 0)
        wall_limit = time.monotonic() + v.wall_factor * seconds + v.wall_grace
        while True:
            for msg in v.pump():
                if not v.from_vehicle(msg) or msg.get_type() not in ("LOCAL_POSITION_NED", "ATTITUDE"):
                    continue
                t = msg.time_boot_ms / 1000
                if not start <= t <= end:
                    continue
                for name, (lo, hi) in wanted.items():
                    kind, attr, scale = QUANTITIES[name]
                    if kind != msg.get_type():
                        continue
                    value = getattr(msg, attr) * scale
                    seen[name] += 1
                    if not lo <= value <= hi:
                        raise AssertionError(
                            f"{name} = {value:.3f} outside [{lo:g}, {hi:g}] at t={t:.2f} s "
                            f"(held from t={start:.2f} s for {t - start:.2f} of {seconds:g} s)"
                        )
            if v.time() >= end:
                break
            if time.monotonic() > wall_limit:
                raise TimedOut(f"hold_within: simulated time stopped at t={_fmt_t(v.time())} (wanted {end:.2f} s)")
            self.check()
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
        """The metrics contract (helisitl.run.metrics) of the run so far, from the recorder's log up to
        its last complete chunk (the recorder flushes about once a wall second)."""
        from helisitl.logs.logseries import series_from_log

        sc = self.scenario
        deadline = time.monotonic() + 10.0
        while True:  # the first chunk may not be on disk yet
            try:
                series = series_from_log(self.log_path, sc.gains.thrust_fullscale, sc.gains.torque_fullscale,
                                         sc.control_dt_us * 1e-6)  # fmt: skip
                if len(series["t"]):
                    break
            except Exception:  # noqa: BLE001 - a log without a complete chunk yet
                if time.monotonic() > deadline:
                    raise
            if time.monotonic() > deadline:
                raise RunFailed(f"no complete chunk with the run's channels in {self.log_path} after 10 s")
            time.sleep(0.5)
        series["lost"] = self.children["simulator"].poll() == EXIT_LOST
        return metrics_mod.compute(series)

    def report(self, lines: int = 15) -> str:
        """What a failure report shows: the log, the processes, the telemetry tail, the STATUSTEXTs."""
        out = [f"run id: {self.run_id}", f"log: {self.log_path}", f"options: {self.options}"]
        status = ", ".join(f"{n} {_status(p)}" for n, p in self.children.items())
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
        for name, proc in self.children.items():
            if proc.poll() not in (None, 0, -2, 130, -9):
                out.append(f"{name} output (last lines):")
                out += ["  " + line for line in self.output_tail(name)]
        return "\n".join(out)


def _status(proc: subprocess.Popen) -> str:
    code = proc.poll()
    return "running" if code is None else f"exited {code}"


# -- fault injection ------------------------------------------------------------------------
# name -> the simulator's option; the hostile-input issue's injector (bus/bridge drop, delay,
# reorder, duplicate, corrupt; kill or pause a process) plugs in through the pytest hook
# ``pytest_heli_fault`` (helisitl.run.pytest_plugin), which gets every name not listed here.
SIM_FAULTS = {"drop_state": "--drop-state"}


def fault_args(faults) -> list[str]:
    out = []
    for name, value in faults:
        if name in SIM_FAULTS:
            out += [SIM_FAULTS[name], str(value)]
    return out


def parse_faults(text) -> tuple[tuple[str, str], ...]:
    """'drop_state=1.0:1.6, other=x' (or a dict) -> (('drop_state', '1.0:1.6'), ('other', 'x'))."""
    if not text:
        return ()
    if isinstance(text, dict):
        return tuple((str(k), str(v)) for k, v in text.items())
    out = []
    for part in str(text).replace(";", ",").split(","):
        if not part.strip():
            continue
        name, sep, value = part.partition("=")
        if not sep:
            raise ValueError(f"fault {part.strip()!r}: expected NAME=VALUE, e.g. drop_state=1.0:1.6")
        out.append((name.strip(), value.strip()))
    return tuple(out)


def check_sim_fault(name: str, value: str) -> None:
    if name == "drop_state":
        from simulator.process import parse_window

        parse_window(value)  # argparse.ArgumentTypeError with the reason


# -- in-process -----------------------------------------------------------------------------
class Flight:
    """An in-process run of ``options`` (the same cores, float32 wire rounding, no processes):
    ``log`` (inprocess.RunLog), ``series``, ``metrics``, and ``hold_within`` on its arrays."""

    def __init__(self, options: Options, duration: float | None = None):
        from . import inprocess
        from . import scenario as scenario_mod

        sc = scenario_mod.load(options.scenario)
        overrides = controller_overrides(options.controller)
        if overrides:
            sc = sc.with_gains(**overrides)
        self.options, self.scenario = options, sc
        self.log = inprocess.run(sc, duration=duration, seed=options.seed)
        self.series = inprocess.series_from_runlog(self.log)
        self.metrics = metrics_mod.compute(self.series)

    def values(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """(t, values) of a quantity in the units of the bounds (m, m/s, degrees)."""
        col = _STATE_COLUMNS[quantity(name)]
        scale = DEG if col >= 6 else 1.0
        return self.log.t, self.log.meas[:, col].astype(np.float64) * scale

    def hold_within(self, between: tuple[float, float], **bounds) -> None:
        """Fail unless every step with ``between[0] <= t <= between[1]`` is inside ``bounds``."""
        t0, t1 = between
        if self.log.t.size == 0 or self.log.t[-1] < t1 - 2 * self.log.dt:
            raise AssertionError(f"the run ended at t={self.log.t[-1] if self.log.t.size else 0:.2f} s, "
                                 f"before {t1:g} s{' (vehicle lost)' if self.log.lost else ''}")  # fmt: skip
        for name, (lo, hi) in _bounds(bounds).items():
            t, values = self.values(name)
            inside = (t >= t0) & (t <= t1)
            bad = np.nonzero(inside & ((values < lo) | (values > hi)))[0]
            if bad.size:
                k = bad[0]
                raise AssertionError(f"{name} = {values[k]:.3f} outside [{lo:g}, {hi:g}] at t={t[k]:.3f} s "
                                     f"({bad.size} steps outside between {t0:g} and {t1:g} s)")  # fmt: skip
