"""``heli-log export``: a log's raw data as CSV files that any tool reads.

One file per message type and source, ``<NAME>_<sys>_<comp>.csv`` (HEARTBEAT comes from the
autopilot and from the simulator, and a plot should not mix them), decoded from the raw frames:
first column ``time_s`` (simulated seconds: the message's own ``time_usec`` when it has one,
else the log time), then every field in declared order, arrays spread over ``field[0]``,
``field[1]``, ... Values are written so that they read back exactly: float32 with 9 significant
digits, doubles with 17, integers as integers, NaN as ``nan``. Every message is kept, in the
order recorded (a state the lockstep simulator re-sent appears twice). Process log lines go to
``log_<process>.csv``. ``--topic`` keeps only the channels whose topic or message name matches
one of the shell-style patterns (``ODOMETRY``, ``HELI_CTRL_*``, ``/raw/1/220/*``).
"""

from __future__ import annotations

import csv
import fnmatch
import operator
from pathlib import Path

from . import logread

FORMATS = {"float": "%.9g", "double": "%.17g", "char": "%s"}


def topic_filter(patterns: list[str] | None):
    """A predicate on topics: raw and log channels matching any pattern (all when none)."""

    def wanted(topic: str) -> bool:
        if not (topic.startswith("/raw/") or topic.startswith("/log/")):
            return False
        if not patterns:
            return True
        name = topic.rsplit("/", 1)[-1]
        return any(fnmatch.fnmatchcase(topic, p) or fnmatch.fnmatchcase(name, p) for p in patterns)

    return wanted


def _header_and_format(layout) -> tuple[list[str], str, list[int]]:
    names, formats, order = ["time_s"], ["%s"], []
    for name, ftype, array_len, idx in layout.fields:
        fmt = FORMATS.get(ftype, "%d")
        if array_len:
            names += [f"{name}[{k}]" for k in range(len(idx))]
        else:
            names.append(name)
        formats += [fmt] * (1 if ftype == "char" else len(idx))
        order += idx[:1] if ftype == "char" else idx
    return names, ",".join(formats), order


def _times(table: logread.Table) -> list[str]:
    if table.layout.time_index is not None:
        return [f"{us * 1e-6:.6f}" for us in table.column("time_usec").tolist()]
    return [f"{ns * 1e-9:.9f}" for ns in table.log_time.tolist()]


def write_table(table: logread.Table, path: Path) -> int:
    names, template, order = _header_and_format(table.layout)
    pick = operator.itemgetter(*order) if len(order) > 1 else (lambda row: (row[order[0]],))
    rows = table.items.tolist()
    times = _times(table)
    with open(path, "w", newline="") as f:
        if table.layout.has_text:  # text can hold commas and quotes: let csv quote it
            writer = csv.writer(f)
            writer.writerow(names)
            for t, row in zip(times, rows, strict=True):
                values = [v.decode("ascii", errors="replace") if isinstance(v, bytes) else v for v in pick(row)]
                writer.writerow([t, *(fmt % v for fmt, v in zip(template.split(",")[1:], values, strict=True))])
        else:
            f.write(",".join(names) + "\n")
            line = "%s," + template.split(",", 1)[1] + "\n" if len(names) > 1 else "%s\n"
            f.writelines(line % (t, *pick(row)) for t, row in zip(times, rows, strict=True))
    return len(rows)


def write_log_lines(entries: list[tuple[int, dict]], path: Path) -> int:
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["time_s", "level", "name", "message"])
        for ns, e in entries:
            writer.writerow([f"{ns * 1e-9:.9f}", e.get("level", ""), e.get("name", ""), e.get("message", "")])
    return len(entries)


def export_csv(path, out_dir, patterns: list[str] | None = None) -> tuple[list[tuple[Path, int]], bool]:
    """Write the CSV files; returns ([(file, rows)], truncated). LogError if no channel matches."""
    log = logread.read(path, topic_filter(patterns))
    out = Path(out_dir)
    if not log.tables and not log.json:
        shown = ", ".join(patterns) if patterns else "any raw or log channel"
        raise logread.LogError(f"{path}: no channel matches {shown} (see `heli-log info` for the channels)")
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for topic, table in sorted(log.tables.items()):
        _raw, sysid, compid, name = topic.split("/")[1:5]
        file = out / f"{name}_{sysid}_{compid}.csv"
        written.append((file, write_table(table, file)))
    for topic, entries in sorted(log.json.items()):
        file = out / f"log_{topic.rsplit('/', 1)[-1]}.csv"
        written.append((file, write_log_lines(entries, file)))
    return written, log.truncated
