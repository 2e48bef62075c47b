"""``python -m helisitl.run.guard MODULE ARGS...``: run MODULE as ``__main__``, killed with its parent.

The test fixtures start every process through this: Linux's PR_SET_PDEATHSIG makes the kernel
send SIGKILL to the process when the thread that started it ends, however it ends (a pytest killed
with SIGKILL, a crashed xdist worker), so a test's processes never outlive it. A parent that died
before the signal was armed is caught by comparing the parent pid with ``HELI_GUARD_PARENT``.
Elsewhere than Linux the module simply runs (the fixtures' teardown still stops it).
SIGUSR1 makes the process print the Python stack of each of its threads to stderr (faulthandler):
the launcher asks a stalled simulator and autopilot for theirs before it stops them.
"""

from __future__ import annotations

import faulthandler
import os
import runpy
import signal
import sys

from helisitl.run import placement

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
PARENT_ENV = "HELI_GUARD_PARENT"


def arm_death_signal() -> None:
    if not sys.platform.startswith("linux"):
        return
    import ctypes

    try:
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    except (OSError, AttributeError):
        return
    expected = os.environ.get(PARENT_ENV)
    if expected is not None and os.getppid() != int(expected):  # orphaned before prctl took effect
        os._exit(1)


def main() -> None:
    if len(sys.argv) < 2:
        sys.exit("usage: python -m helisitl.run.guard MODULE [ARGS...]")
    arm_death_signal()
    if hasattr(signal, "SIGUSR1"):
        faulthandler.register(signal.SIGUSR1, all_threads=True)
    placement.apply_from_env()  # before the module starts any thread: they all inherit it
    module = sys.argv[1]
    sys.argv = [module, *sys.argv[2:]]
    runpy.run_module(module, run_name="__main__", alter_sys=True)


if __name__ == "__main__":
    main()
