"""A user's controller's named signals (:mod:`autopilot.api`) in a run log.

They are the HELI_CTRL_USER channel (one message per control frame, the values and their comma-separated
names), written by heli-autopilot and by the in-process log writer alike. :func:`read_signals` gives them by
name, :func:`pick` the ones asked for; :func:`helisitl.logs.logplot.signals_figure` draws them (``heli-log
plot``: all of them when the log has any, ``--signals a,b`` by name).
"""

from __future__ import annotations

import numpy as np

from . import logread
from .logread import LogError

CHANNEL = "HELI_CTRL_USER"


def read_signals(path, sysid: int | None = None) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(t in s, {name: values}) of a log's HELI_CTRL_USER (``sysid``: that vehicle's), the first copy of each
    stamp; empty when the log has none (a shipped controller publishes no signals)."""
    log = logread.read(path, logread.raw_topics(CHANNEL, sysid=sysid))
    table = log.raw(CHANNEL)
    if table is None or len(table) == 0:
        return np.zeros(0), {}
    stamps, rows = np.unique(table.column("time_usec"), return_index=True)
    values, count = table.column("value")[rows], table.column("count")[rows]
    names = table.column("names")[rows]
    first = names[0].decode() if isinstance(names[0], bytes) else str(names[0])
    labels = first.split(",") if first else []
    if any(n != names[0] for n in names) or (count != len(labels)).any():
        raise LogError(f"{path}: the HELI_CTRL_USER names change within the log (two controllers in one log?)")
    return stamps * 1e-6, {name: values[:, i].astype(np.float64) for i, name in enumerate(labels)}


def pick(available: dict, wanted: str | None) -> list[str]:
    """The names of ``wanted`` (comma-separated; None or "all": every one); LogError naming an unknown one."""
    if not available:
        raise LogError(f"no {CHANNEL} in this log: its controller published no signals (a shipped one?)")
    if wanted in (None, "", "all"):
        return list(available)
    names = [n.strip() for n in wanted.split(",") if n.strip()]
    unknown = [n for n in names if n not in available]
    if unknown:
        raise LogError(f"no signal {unknown[0]!r} in this log (it has: {', '.join(available)})")
    return names
