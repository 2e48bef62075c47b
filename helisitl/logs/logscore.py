"""A run's metrics from its log in a process of its own: ``python -m helisitl.logs.logscore LOG THRUST TORQUE DT
[--lost] [--sysid N]`` prints ``metrics.compute`` of the log's series (of vehicle N in a fleet's log) as JSON
(floats exact: JSON keeps their repr).

Scoring streams the five step channels (:mod:`.logsteps`: memory bounded by a block of steps, ~0.1 GB, plus
12 bytes a step; it read them whole before, ~0.47 GB per 1000 simulated seconds of a 250 Hz hover). A process
that lives on after the scoring (the launcher of ``heli-sitl run``, a long-lived harness) would still keep its
peak as its own resident memory, so the launcher scores in this short-lived child (:func:`score_in_child`)
and its memory stays flat whatever the run's length.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

SCORE_TIMEOUT_S = 600.0  # wall seconds a child gets: ~10 s per simulated hour here, much more under load


class ScoreFailed(RuntimeError):
    """The scoring child failed; the message is its last line of stderr."""


def score(path, thrust_fullscale: float, torque_fullscale: float, dt: float, lost: bool = False,
          sysid: int | None = None) -> dict:  # fmt: skip
    """``metrics.compute`` of the log's series (in this process), streamed (:mod:`.logsteps`)."""
    from . import logsteps

    return logsteps.metrics(path, lost=lost, scales=(thrust_fullscale, torque_fullscale, dt), sysid=sysid).metrics


def score_in_child(path, thrust_fullscale: float, torque_fullscale: float, dt: float, lost: bool = False,
                   timeout: float = SCORE_TIMEOUT_S, sysid: int | None = None) -> dict:  # fmt: skip
    """:func:`score` in a child process (module doc); the same values. Raises ScoreFailed naming why."""
    argv = [sys.executable, "-m", __name__, str(path), repr(float(thrust_fullscale)),
            repr(float(torque_fullscale)), repr(float(dt))] + (["--lost"] if lost else [])  # fmt: skip
    argv += ["--sysid", str(sysid)] if sysid is not None else []
    try:
        done = subprocess.run(argv, capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        raise ScoreFailed(f"scoring {path} took more than {timeout:g} s") from None
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or [f"exit status {done.returncode}"])[-1]
        raise ScoreFailed(f"scoring {path} failed: {last}")
    return json.loads(done.stdout)


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    lost = "--lost" in args
    args = [a for a in args if a != "--lost"]
    sysid = None
    if "--sysid" in args[:-1]:
        at = args.index("--sysid")
        sysid, args = int(args[at + 1]), args[:at] + args[at + 2 :]
    if len(args) != 4:
        print("usage: python -m helisitl.logs.logscore LOG THRUST_FULLSCALE TORQUE_FULLSCALE DT [--lost]",
              file=sys.stderr)  # fmt: skip
        return 2
    try:
        values = [float(a) for a in args[1:]]
    except ValueError:
        print(f"logscore: THRUST_FULLSCALE, TORQUE_FULLSCALE and DT must be numbers, got {args[1:]}", file=sys.stderr)
        return 2
    from .logread import LogError

    try:
        result = score(Path(args[0]), *values, lost=lost, sysid=sysid)
    except LogError as exc:
        print(f"logscore: {exc}", file=sys.stderr)
        return 2
    json.dump(result, sys.stdout)
    return 0


if __name__ == "__main__":
    sys.exit(main())
