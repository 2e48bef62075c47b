"""Which CPUs a run's processes use: the lockstep pair on one CPU, the rest on the others.

The simulator and the autopilot strictly alternate (the plant waits for the command, the
autopilot for the next state), so one CPU is enough for both, and there each hand-off is a
switch on that CPU rather than a wake-up sent to the other one (on this 2-core KVM machine an
inter-processor wake-up is a VM exit). The recorder and the launcher then work on the other CPUs
and never preempt the pair. Measured with ``bench/realtime.py`` (paper job, lockstep, recorder on):
the command-response round trip fell from ~410 to ~300 us per control frame, the real-time factor
unchanged.

Only the pair's main threads on its CPU, by default (``HELI_PIN_SPLIT=0``: every thread of the pair there):
the threads a process starts for zenoh (its runtime, the puts of the log batches and the telemetry, ~30 us
of CPU a put) work on the others' CPUs, beside the recorder (the children start there,
:data:`THREADS_ENV`, and move their main thread to the pair's CPU once their sessions are open:
:func:`helisitl.transport.local_line.pin_main_thread`). So the pair's CPU does only the two loops' own work,
and the puts' hand-offs overlap with it. By measurement (the paper run, 180 s, lockstep, recorder on, this
2-core machine, quiet, the three placements alternating, two rounds): split x22.31 / 22.54, the whole pair
on its CPU x18.27 / 18.26, unpinned (``--no-pin``) x19.99 / 19.89; the pair's own CPU per frame ~77 us
(simulator) either way, its wait for each answer 127 against 136 us. The price: the pair's zenoh threads
share the others' CPU with the recorder and whatever else runs there, so a machine busy on that CPU slows
the pair's puts (a GIL hand-off to a zenoh thread waiting for the busy CPU): with three Foxglove clients on
this 2-core machine (``bench/live.py --rounds 3``, the clients on the others' CPU) split flew x19.4-21.0 against
x20.4-21.8 without, 0.934 / 0.991 / 0.952 (bench/results/live-s7.txt), where the whole pair on its CPU kept
0.97-0.99 of x18 (bench/results/live-s6.txt): faster either way, no frame lost, the metrics equal. An earlier
measurement (before the live view's decimation and the waker's fix) had split within the spread of the whole
pair and the recorder losing frames beside three viewers.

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

from helisitl.transport.local_line import CPUS_ENV, THREADS_ENV, confine, parse_cpus  # noqa: F401 - also here

SPLIT_ENV = "HELI_PIN_SPLIT"  # "0": the pair's zenoh threads on its CPU too (module doc: split is the default)
LOCK_DIR = Path(tempfile.gettempdir()) / "heli-sitl-cpus"


@dataclasses.dataclass
class Placement:
    pair: int  # the CPU of the simulator and the autopilot (their main threads, when ``split``)
    others: frozenset[int]  # the recorder's (and the launcher's), and the pair's other threads when ``split``
    _lock_fd: int = dataclasses.field(default=-1, repr=False)
    split: bool = False  # the pair's zenoh threads on the others' CPUs (reserve's default; HELI_PIN_SPLIT=0: not)

    def env(self, lockstep_pair: bool) -> dict[str, str]:
        """The environment entries for a child: the pair's CPU (and where its other threads go), or the others'."""
        if not lockstep_pair:
            return {CPUS_ENV: format_cpus(self.others)}
        out = {CPUS_ENV: str(self.pair)}
        if self.split:
            out[THREADS_ENV] = format_cpus(self.others)
        return out

    def describe(self) -> str:
        threads = ", their zenoh threads with the others" if self.split else ""
        return f"simulator and autopilot on CPU {self.pair}{threads}, the others on {format_cpus(self.others)}"

    def release(self) -> None:
        if self._lock_fd >= 0:
            os.close(self._lock_fd)  # the flock goes with it
            self._lock_fd = -1


def format_cpus(cpus) -> str:
    return ",".join(str(c) for c in sorted(cpus))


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
            return Placement(cpu, frozenset(allowed - {cpu}), fd, split=os.environ.get(SPLIT_ENV, "1") != "0")
    return None


def apply_from_env() -> None:
    """In a child: confine this process (its threads to come) to the CPUs the launcher chose, if any: a
    lockstep process's to those of its other threads (:func:`~helisitl.transport.local_line.pin_main_thread`
    moves the main one later)."""
    confine(os.environ.get(THREADS_ENV) or os.environ.get(CPUS_ENV))
