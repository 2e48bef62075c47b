"""One supervisor for a run's child processes: start them, watch them (exited, stopped, lost), stop them.

``heli-sitl run`` and the test harness start their children through it alike, so a stopped child
(SIGSTOP: seen in /proc for :data:`STOPPED_S`) fails a test run as it fails ``heli-sitl run``. Every child
runs through :mod:`helisitl.run.guard` in a process group of its own: the kernel kills it if its parent
dies, however it dies, and a stuck child is killed with whatever it started. A normal stop is SIGINT
(the recorder finishes its log), then SIGKILL to the group after :data:`STOP_S`; the simulator may
finish on its own (status 0, or :data:`~helisitl.protocol.constants.EXIT_LOST` for a lost vehicle).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

from helisitl.protocol.constants import EXIT_LOG_WRITE, EXIT_LOST

from . import guard
from .plan import RECORDER, SIMULATOR, ChildSpec

STOPPED_S = 1.0  # a child stopped (SIGSTOP) this long fails the run
STOP_S = 15.0  # wall seconds a child gets to stop on SIGINT before its group is killed
FINISHED = {SIMULATOR: (0, EXIT_LOST)}  # the exit statuses that end a child's part of the run, not fail it
# what a known exit status means, said after it
EXPLAINED = {(RECORDER, EXIT_LOG_WRITE): ": it could not write the log (a full or failing disk; where and why above)"}


class ChildFailed(RuntimeError):
    """A child of the run exited, is stopped, or did not come up; the message names it."""


def proc_stat(pid: int) -> list[str]:
    """The fields of /proc/PID/stat after the command name (state first); [] if unknown."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return []


def process_state(pid: int) -> str:
    """The state letter of a process in /proc (R, S, D, T stopped, t traced, Z zombie); "" if unknown."""
    fields = proc_stat(pid)
    return fields[0] if fields else ""


def spawn(argv, env: dict | None = None, **popen) -> subprocess.Popen:
    """``python -m helisitl.run.guard ARGV`` in a process group of its own, killed with this process."""
    env = {**os.environ, **(env or {}), guard.PARENT_ENV: str(os.getpid())}
    return subprocess.Popen([sys.executable, "-m", "helisitl.run.guard", *argv], stdin=subprocess.DEVNULL, env=env,
                            process_group=0, **popen)  # fmt: skip


def kill_group(proc: subprocess.Popen) -> None:
    try:
        os.killpg(proc.pid, signal.SIGKILL)  # its group: whatever it started goes too
    except (ProcessLookupError, PermissionError):
        pass
    proc.wait()


class Child:
    """One supervised child process; ``output``: a file its stdout and stderr go to (None: this process's)."""

    def __init__(self, name: str, args: list[str], env: dict | None = None, output: Path | None = None):
        self.name = name
        self.output = output
        self.stopped_since: float | None = None
        if output is None:
            self.proc = spawn(args, env)
            return
        output.parent.mkdir(parents=True, exist_ok=True)
        with open(output, "w") as out:  # the child holds its own copy
            self.proc = spawn(args, env, stdout=out, stderr=subprocess.STDOUT)

    @classmethod
    def from_spec(cls, spec: ChildSpec, output: Path | None = None) -> Child:
        return cls(spec.name, list(spec.argv), dict(spec.env), output)

    def poll(self) -> int | None:
        return self.proc.poll()

    def check(self, now: float | None = None, finished: tuple[int, ...] = ()) -> None:
        """Raise ChildFailed if the child exited (with a status not in ``finished``) or has been stopped
        for :data:`STOPPED_S` (the first look that sees it stopped starts that clock)."""
        code = self.proc.poll()
        if code is not None:
            if code in finished:
                return
            why = EXPLAINED.get((self.name, code), "")
            raise ChildFailed(f"{self.name} exited with status {code}{why}")
        if process_state(self.proc.pid) in ("T", "t"):
            now = time.monotonic() if now is None else now
            if self.stopped_since is None:
                self.stopped_since = now
            elif now - self.stopped_since >= STOPPED_S:
                raise ChildFailed(f"{self.name} (pid {self.proc.pid}) is stopped (SIGSTOP), for "
                                  f"{now - self.stopped_since:.1f} s")  # fmt: skip
        else:
            self.stopped_since = None

    def status(self) -> str:
        """running, stopped, lost (the simulator lost the vehicle) or exited N."""
        code = self.proc.poll()
        if code is None:
            return "stopped" if process_state(self.proc.pid) in ("T", "t") else "running"
        return "lost" if self.name == SIMULATOR and code == EXIT_LOST else f"exited {code}"

    def output_tail(self, lines: int = 8) -> list[str]:
        if self.output is None:
            return []
        try:
            return self.output.read_text(errors="replace").splitlines()[-lines:]
        except OSError:
            return []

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
        kill_group(self.proc)

    def stop(self, timeout: float = STOP_S) -> int | None:
        if self.proc.poll() is None:
            self.interrupt()
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                pass
        self.kill_group()  # whatever it started is gone too, even when it exited itself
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
            pass
        child.kill_group()


class Supervisor:
    """The children of one run, by name, in the order they were started."""

    def __init__(self, output_dir: Path | None = None):
        self.output_dir = output_dir
        self.children: dict[str, Child] = {}
        self.finished = dict(FINISHED)  # a run may add to it (heli-sitl run --on-log-error continue: the recorder's)

    def start(self, spec: ChildSpec) -> Child:
        output = self.output_dir / f"{spec.name}.out" if self.output_dir is not None else None
        child = self.children[spec.name] = Child.from_spec(spec, output)
        return child

    def check(self, now: float | None = None, skip: Child | None = None) -> None:
        """Raise ChildFailed naming the first child that exited (the simulator may finish) or is stopped."""
        now = time.monotonic() if now is None else now
        for child in self.children.values():
            if child is not skip:
                child.check(now, self.finished.get(child.name, ()))

    def wait(self, predicate: Callable[[], bool], what: str, timeout: float) -> None:
        """Until ``predicate()`` holds, the children checked meanwhile; ChildFailed after ``timeout`` wall s."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.check()
            if predicate():
                return
        raise ChildFailed(f"no {what} within {timeout:g} s")

    def resume_all(self) -> None:
        for child in self.children.values():
            child.resume()

    def stop_in_reverse(self, timeout: float = STOP_S) -> None:
        """Each child stopped in turn, the last started first (the recorder last: it hears the others' goodbyes)."""
        self.resume_all()
        for child in reversed(list(self.children.values())):
            child.stop(timeout)

    def stop_all(self, budget: float) -> None:
        stop_all(list(self.children.values()), budget)
