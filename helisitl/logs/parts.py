"""Split logs: one run as a numbered set of MCAP parts, each valid on its own, read back as one log.

``heli-sitl run --log-split SIZE|DURATION`` and ``heli-log record --split SIZE|DURATION`` (``200MB``, ``600s``)
write the log ``<dir>/<name>.mcap`` as the folder ``<dir>/<name>/`` holding ``<name>.000.mcap``,
``<name>.001.mcap``, ... (:func:`part_path`). Every part has the header, every schema and channel the run has
used so far (registered again, in the same order: the ids are the same in every part), the run's metadata
record and a :data:`PART_METADATA` record (its index, the run's log time where it starts); the recorder's
summary (:data:`~helisitl.logs.channels.RECORDER_METADATA`) is in the last part.

A part ends once it holds SIZE bytes or DURATION simulated seconds, at a control-frame boundary: the next part
starts with the simulator's state (ODOMETRY) of a new control step. A frame of the step before that comes
over another link after it (the autopilot's, batched) lands in the new part: read as one log (every
``heli-log`` command takes the folder or its first part, :func:`parts_of`; a later part named alone is read
alone) the set holds exactly the messages of an unsplit log, in the same order on every channel.
"""

from __future__ import annotations

import dataclasses
import errno
import os
import re
from pathlib import Path

from .channels import RUN_METADATA, new_writer
from .partnames import _PART, PART_DIGITS, part_path, parts_of, set_folder  # noqa: F401 - the names also here

FAULTS_ENV = "HELI_LOG_FAULTS"  # "enospc_after=BYTES": the log's files fail as a full disk would after BYTES (tests)
PART_METADATA = "heli-sitl.part"
REJOIN_METADATA = "heli-sitl.rejoin"  # a recorder restarted mid-run: the control frames it did not hear
_SPLIT = re.compile(r"^\s*(?P<value>\d+(?:\.\d*)?)\s*(?P<unit>MB|M|s)\s*$", re.IGNORECASE)


@dataclasses.dataclass(frozen=True)
class Split:
    """Where parts end: after ``max_bytes`` bytes of file or ``max_ns`` of simulated time (one of them)."""

    max_bytes: int | None = None
    max_ns: int | None = None

    def due(self, size: int, span_ns: int) -> bool:
        return (self.max_bytes is not None and size >= self.max_bytes) or (
            self.max_ns is not None and span_ns >= self.max_ns
        )

    def describe(self) -> str:
        return f"{self.max_bytes / 1e6:g}MB" if self.max_bytes is not None else f"{self.max_ns / 1e9:g}s"


def parse_split(text: str) -> Split:
    """``200MB`` (megabytes of file, 10^6 bytes) or ``600s`` (simulated seconds); ValueError otherwise."""
    m = _SPLIT.match(text or "")
    if m is None or not float(m["value"]) > 0:
        raise ValueError(f"a split is SIZE_MB with MB or DURATION_S with s, e.g. 200MB or 600s, got {text!r}")
    value = float(m["value"])
    if m["unit"].lower() == "s":
        return Split(max_ns=round(value * 1e9))
    return Split(max_bytes=max(1, round(value * 1e6)))


def fault_budget(text: str | None = None) -> int | None:
    """The bytes the log may take before its writes fail with ENOSPC (:data:`FAULTS_ENV`), None: no fault."""
    text = os.environ.get(FAULTS_ENV, "") if text is None else text
    key, _, value = text.partition("=")
    if key.strip() != "enospc_after":
        return None
    try:
        return max(0, int(value))
    except ValueError:
        return None


def _run_id(part: Path) -> str | None:
    from .logread import read_messages

    return read_messages(part).metadata.get(RUN_METADATA, {}).get("run_id")


def last_state_us(log: Path, topic: str) -> int | None:
    """The newest stamp (us) of ``topic`` (the simulator's raw ODOMETRY) in the parts of the split log ``log``
    already written, the last readable one's, None if there is none (a restarted recorder's gap starts there)."""
    from .logread import read

    for part in reversed(parts_of(set_folder(log))):
        if not _PART.match(part.name):
            continue
        table = read(part, (topic,)).tables.get(topic)
        if table is not None and len(table):
            return int(table.column("time_usec").max())
    return None


class _FullDisk:
    """A file whose writes fail with ENOSPC once the log's budget of bytes is spent (shared by the parts)."""

    def __init__(self, file, budget: list[int]):
        self._file, self._budget = file, budget

    def write(self, data) -> int:
        if len(data) > self._budget[0]:
            raise OSError(errno.ENOSPC, f"{os.strerror(errno.ENOSPC)} (injected by {FAULTS_ENV})")
        self._budget[0] -= len(data)
        return self._file.write(data)

    def flush(self) -> None:
        self._file.flush()

    def tell(self) -> int:
        return self._file.tell()

    def close(self) -> None:
        self._file.close()


class PartedWriter:
    """The MCAP writer of a log, split or not: the calls of mcap's ``Writer`` that the writers of a run log use,
    onto the current part; :meth:`cut` finishes it and opens the next with every registration replayed."""

    def __init__(self, path: Path, metadata: dict | None, library: str, split: Split | None = None):
        self.path, self.split, self.library = Path(path), split, library
        self.metadata = {str(k): str(v) for k, v in (metadata or {}).items()}
        self._registrations: list[tuple] = []  # ("schema" | "channel", args, id), in the order made
        self.index = self._resume_index() if split is not None else -1
        self.resumed = self.index >= 0  # this run's set had parts: a restarted recorder goes on after them
        self.paths: list[Path] = []
        budget = fault_budget()
        self._budget = None if budget is None else [budget]
        self._open(0)

    def _resume_index(self) -> int:
        """The index of the last part of this run already in the set (a restarted recorder goes on after it);
        -1 for a new set, and a set of another run is replaced, as a new file replaces an old one."""
        found = [p for p in parts_of(set_folder(self.path)) if _PART.match(p.name)]
        if not found:
            return -1
        if self.metadata.get("run_id") and _run_id(found[-1]) == self.metadata["run_id"]:
            return int(_PART.match(found[-1].name)["index"])
        for old in found:
            old.unlink()
        return -1

    def _open(self, start_ns: int) -> None:
        self.index += 1
        path = part_path(self.path, self.index) if self.split is not None else self.path
        path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(path, "wb")  # noqa: SIM115 - closed by cut() or finish()
        if self._budget is not None:
            self._file = _FullDisk(self._file, self._budget)
        self.writer = new_writer(self._file, self.library)
        self.paths.append(path)
        if self.metadata:
            self.writer.add_metadata(RUN_METADATA, self.metadata)
        if self.split is not None:
            self.writer.add_metadata(PART_METADATA, {"index": str(self.index), "start_ns": str(start_ns),
                                                     "split": self.split.describe()})  # fmt: skip
        for kind, args, ident in self._registrations:
            again = self.writer.register_schema(*args) if kind == "schema" else self.writer.register_channel(*args)
            assert again == ident, (kind, args, again, ident)  # the ids of every part are the first part's
        self.start_ns = start_ns

    @property
    def size(self) -> int:
        """Bytes of the current part on disk (the chunk being filled not counted)."""
        return self._file.tell()

    def due(self, log_ns: int) -> bool:
        return self.split is not None and self.split.due(self.size, log_ns - self.start_ns)

    def cut(self, start_ns: int) -> None:
        """Finish the current part and open the next, which starts at log time ``start_ns``."""
        self.writer.finish()
        self._file.close()
        self._open(start_ns)

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        ident = self.writer.register_schema(name, encoding, data)
        self._registrations.append(("schema", (name, encoding, data), ident))
        return ident

    def register_channel(self, topic: str, message_encoding: str, schema_id: int) -> int:
        ident = self.writer.register_channel(topic, message_encoding, schema_id)
        self._registrations.append(("channel", (topic, message_encoding, schema_id), ident))
        return ident

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int) -> None:
        self.writer.add_message(channel_id, log_time, data, publish_time)

    def add_metadata(self, name: str, data: dict) -> None:
        self.writer.add_metadata(name, data)

    def flush(self) -> None:
        self.writer.flush()  # the chunk being filled too: on disk, readable

    def finish(self) -> None:
        try:
            self.writer.finish()
        finally:
            self._file.close()

    def abandon(self) -> None:
        """Close the current part as it stands (its writes failed): readable to its last complete chunk."""
        try:
            self._file.close()
        except OSError:
            pass
