"""Which CPUs a run's processes use: the lockstep pair on one CPU, the rest on the others.

The simulator and the autopilot strictly alternate (the plant waits for the command, the
autopilot for the next state), so one CPU is enough for both, and there each hand-off is a
switch on that CPU rather than a wake-up sent to the other one (on this 2-core KVM machine an
inter-processor wake-up is a VM exit). The recorder and the launcher then work on the other CPUs
and never preempt the pair. Measured with ``bench/realtime.py`` (paper job, lockstep, recorder on):
the command-response round trip fell from ~410 to ~300 us per control frame, the real-time factor
unchanged.

Runs side by side must not put their pairs on one CPU: each run takes a CPU with an exclusive
``flock`` on a file per CPU in the temporary directory, held until the launcher exits (the kernel
releases it however the launcher dies). With fewer than two usable CPUs, or none left free,
nothing is pinned. The children apply :data:`CPUS_ENV` themselves (:mod:`helisitl.run.guard`),
before any thread starts, so that every thread they start inherits it.
"""

from __future__ import annotations

import dataclasses
import fcntl
import os
import tempfile
from pathlib import Path

CPUS_ENV = "HELI_CPUS"  # comma-separated CPU numbers a child of the launcher confines itself to
LOCK_DIR = Path(tempfile.gettempdir()) / "heli-sitl-cpus"


@dataclasses.dataclass
class Placement:
    pair: int  # the CPU of the simulator and the autopilot
    others: frozenset[int]  # the recorder's (and the launcher's)
    _lock_fd: int = dataclasses.field(default=-1, repr=False)

    def env(self, lockstep_pair: bool) -> dict[str, str]:
        """The environment entry for a child: the pair's CPU, or the others'."""
        cpus = {self.pair} if lockstep_pair else self.others
        return {CPUS_ENV: ",".join(str(c) for c in sorted(cpus))}

    def describe(self) -> str:
        return f"simulator and autopilot on CPU {self.pair}, the others on {format_cpus(self.others)}"

    def release(self) -> None:
        if self._lock_fd >= 0:
            os.close(self._lock_fd)  # the flock goes with it
            self._lock_fd = -1


def format_cpus(cpus) -> str:
    return ",".join(str(c) for c in sorted(cpus))


def parse_cpus(text: str) -> set[int]:
    """``"1"`` or ``"0,2,3"`` -> a set of CPU numbers (ValueError when malformed)."""
    cpus = {int(part) for part in text.split(",") if part.strip()}
    if not cpus or min(cpus) < 0:
        raise ValueError(f"{CPUS_ENV} must list CPU numbers, e.g. 1 or 0,2, not {text!r}")
    return cpus


def _try_lock(cpu: int) -> int:
    """An open fd holding the exclusive lock of ``cpu``, or -1 when another run holds it (or no lock can be had)."""
    try:
        LOCK_DIR.mkdir(mode=0o1777, exist_ok=True)
        fd = os.open(LOCK_DIR / f"{cpu}.lock", os.O_RDWR | os.O_CREAT, 0o666)
    except OSError:
        return -1
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return fd
    except OSError:
        os.close(fd)
        return -1


def reserve(allowed: set[int] | None = None) -> Placement | None:
    """Take a CPU for a run's lockstep pair (the highest one no other run holds); None: pin nothing."""
    allowed = set(os.sched_getaffinity(0) if allowed is None else allowed)
    if len(allowed) < 2:
        return None
    for cpu in sorted(allowed, reverse=True):
        fd = _try_lock(cpu)
        if fd >= 0:
            return Placement(cpu, frozenset(allowed - {cpu}), fd)
    return None


def apply_from_env() -> None:
    """In a child: confine this process (its threads to come) to the CPUs the launcher chose, if any."""
    text = os.environ.get(CPUS_ENV)
    if not text or not hasattr(os, "sched_setaffinity"):
        return
    try:
        os.sched_setaffinity(0, parse_cpus(text))
    except (ValueError, OSError):
        pass  # a CPU that is not ours (or gone): run anywhere, as without a placement
