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


def topic_filter(patterns: list[str] | None, sysid: int | None = None):
    """A predicate on topics: raw and log channels matching any pattern (all when none); ``sysid``: that system's
    raw channels only (the log lines of every process kept)."""

    def wanted(topic: str) -> bool:
        if not (topic.startswith("/raw/") or topic.startswith("/log/")):
            return False
        if sysid is not None and topic.startswith("/raw/") and topic.split("/")[2] != str(sysid):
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


class TableFile:
    """One CSV file of a raw channel, written block by block (a chunk's rows at a time)."""

    def __init__(self, path: Path, layout):
        self.names, template, order = _header_and_format(layout)
        self.formats = template.split(",")[1:]
        self.pick = operator.itemgetter(*order) if len(order) > 1 else (lambda row: (row[order[0]],))
        self.text = layout.has_text  # text can hold commas and quotes: let csv quote it
        self.line = "%s," + template.split(",", 1)[1] + "\n" if len(self.names) > 1 else "%s\n"
        self.rows = 0
        self._file = open(path, "w", newline="")
        self._csv = csv.writer(self._file) if self.text else None
        if self.text:
            self._csv.writerow(self.names)
        else:
            self._file.write(",".join(self.names) + "\n")

    def write(self, table: logread.Table) -> None:
        rows, times, pick = table.items.tolist(), _times(table), self.pick
        if self.text:
            for t, row in zip(times, rows, strict=True):
                values = [v.decode("ascii", errors="replace") if isinstance(v, bytes) else v for v in pick(row)]
                self._csv.writerow([t, *(fmt % v for fmt, v in zip(self.formats, values, strict=True))])
        else:
            self._file.writelines(self.line % (t, *pick(row)) for t, row in zip(times, rows, strict=True))
        self.rows += len(rows)

    def close(self) -> None:
        self._file.close()


class LogLinesFile:
    """The CSV file of one process's log lines, written block by block."""

    def __init__(self, path: Path):
        self.rows = 0
        self._file = open(path, "w", newline="")
        self._csv = csv.writer(self._file)
        self._csv.writerow(["time_s", "level", "name", "message"])

    def write(self, entries) -> None:
        for ns, e in entries:
            self._csv.writerow([f"{ns * 1e-9:.9f}", e.get("level", ""), e.get("name", ""), e.get("message", "")])
        self.rows += len(entries)

    def close(self) -> None:
        self._file.close()


def write_table(table: logread.Table, path: Path) -> int:
    """One channel's CSV file at once."""
    out = TableFile(path, table.layout)
    try:
        out.write(table)
    finally:
        out.close()
    return out.rows


def export_csv(path, out_dir, patterns: list[str] | None = None,
               sysid: int | None = None) -> tuple[list[tuple[Path, int]], bool]:  # fmt: skip
    """Write the CSV files, chunk by chunk as the log is read (memory bounded by a chunk, not the log: a
    split log's parts one after the other); returns ([(file, rows)] by topic, truncated). LogError if no
    channel matches. ``sysid``: that system's frames only."""
    from .logsteps import each_chunk

    out = Path(out_dir)
    files: dict[str, TableFile | LogLinesFile] = {}

    def file_of(topic: str, make):
        if topic not in files:
            out.mkdir(parents=True, exist_ok=True)
            files[topic] = make()
        return files[topic]

    def on_rows(topic, layout, log_time, rows):
        _raw, sysid, compid, name = topic.split("/")[1:5]
        table = logread.Table(topic, layout, log_time, rows)
        file_of(topic, lambda: TableFile(out / f"{name}_{sysid}_{compid}.csv", layout)).write(table)

    def on_objects(topic, log_time, objects):
        if topic.startswith("/log/"):
            name = topic.rsplit("/", 1)[-1]
            entries = list(zip(log_time.tolist(), objects, strict=True))
            file_of(topic, lambda: LogLinesFile(out / f"log_{name}.csv")).write(entries)

    try:
        truncated = each_chunk(path, topic_filter(patterns, sysid), on_rows, on_objects)
    finally:
        for f in files.values():
            f.close()
    if not files:
        shown = ", ".join(patterns) if patterns else "any raw or log channel"
        raise logread.LogError(f"{path}: no channel matches {shown} (see `heli-log info` for the channels)")
    raws = sorted((t, f) for t, f in files.items() if isinstance(f, TableFile))
    lines = sorted((t, f) for t, f in files.items() if isinstance(f, LogLinesFile))
    return [(Path(f._file.name), f.rows) for _t, f in raws + lines], truncated
