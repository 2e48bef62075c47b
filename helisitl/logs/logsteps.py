"""A run log's metrics, streamed: the step channels chunk by chunk, memory bounded by a chunk, not the log.

``heli-log metrics`` and the launcher's scoring used to read the five step channels whole and build the run's
series (:mod:`.logseries`): ~0.47 GB per 1000 simulated seconds. Here the chunks are read one after the other
(the file's pages already read are given back to the system: :mod:`.logread`), the five channels' rows are
matched by their stamps as they come (:class:`StepAligner`: the steps present in every channel, the first copy
of a re-sent one, as :func:`.logseries.aligned_rows` does for the whole log), each block of matched steps
becomes the series :func:`.logseries.series_from_contents` makes of them (the same per-row values) and goes
into :class:`~helisitl.analysis.streamed.StreamedMetrics`. Two passes: the first counts the steps (numpy's
sums depend on the count), the second scores them. The result is :func:`~helisitl.analysis.metrics.compute`
of the whole series, bit for bit (tests/test_streamed_metrics.py).

A log this cannot match step by step in one pass (a stamp older than the steps already matched, two sources of
one step channel, no ``dt`` in its metadata) is scored the old way, whole (``Streamed.whole`` says so).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from helisitl.protocol.jsonform import layout_by_name

from . import logread, logseries
from .logread import RAW_ENCODING, Log, LogError, Table, _gather_payloads, _Scanner
from .mcapfile import MESSAGE_DATA, U64
from .partnames import parts_of

NAMES = logseries.NAMES
BLOCK_STEPS = 16384  # steps matched and scored at a time: ~30 MB of rows and series


class Unstreamable(Exception):
    """The log cannot be matched step by step in one pass (module doc)."""


class StepAligner:
    """The steps present in all of ``names``, matched as the channels' rows come (in file order per channel);
    ``on_block(rows by name)`` gets them in stamp order, a block at a time."""

    def __init__(self, names, on_block):
        self.names, self.on_block = tuple(names), on_block
        self._pending: dict[str, list] = {n: [] for n in self.names}  # [(stamps, rows)] not matched yet
        self._high: dict[str, int | None] = dict.fromkeys(self.names)
        self._done_below: int | None = None  # every stamp below this has been matched (or found missing)
        self._topic: dict[str, str] = {}
        self._rows = dict.fromkeys(self.names, 0)  # rows pending by name

    def add(self, topic: str, layout, rows: np.ndarray) -> None:
        name = layout.name
        if name not in self._pending or not len(rows):
            return
        if self._topic.setdefault(name, topic) != topic:
            raise Unstreamable(f"two sources of {name}: {self._topic[name]}, {topic}")
        stamps = Table(topic, layout, np.zeros(len(rows), np.int64), rows).column("time_usec").astype(np.int64)
        if self._done_below is not None and stamps.min() < self._done_below:
            raise Unstreamable(f"{topic}: a stamp older than the steps already matched")
        self._pending[name].append((stamps, rows))
        self._rows[name] += len(rows)
        top = int(stamps.max())
        self._high[name] = top if self._high[name] is None else max(self._high[name], top)
        if min(self._rows.values()) >= BLOCK_STEPS:  # then every channel has been heard (few numpy calls a step)
            self._match(min(self._high.values()))

    def finish(self) -> None:
        if all(h is not None for h in self._high.values()):
            self._match(max(self._high.values()) + 1)

    def _match(self, below: int) -> None:
        """Match every step stamped before ``below`` (later copies of the newest may still come)."""
        firsts = {}
        for name in self.names:
            blocks = self._pending[name]
            stamps = np.concatenate([s for s, _ in blocks]) if len(blocks) > 1 else blocks[0][0]
            rows = np.concatenate([r for _, r in blocks]) if len(blocks) > 1 else blocks[0][1]
            now = stamps < below
            self._pending[name] = [(stamps[~now], rows[~now])]
            self._rows[name] = int(np.count_nonzero(~now))
            firsts[name] = (*np.unique(stamps[now], return_index=True), rows[now])
        self._done_below = below
        common = firsts[self.names[0]][0]
        for name in self.names[1:]:
            common = np.intersect1d(common, firsts[name][0], assume_unique=True)
        if common.size:
            self.on_block(common, {n: r[idx[np.searchsorted(u, common)]] for n, (u, idx, r) in firsts.items()})


class _ChunkScanner(_Scanner):
    """The reader's scanner, handing each chunk's rows over instead of keeping them."""

    def __init__(self, path: Path, wanted, on_rows, on_objects):
        super().__init__(path, wanted)
        self.on_rows, self.on_objects = on_rows, on_objects

    def _take(self, info, data, entries) -> None:
        offsets, log_time = entries[:, 1], entries[:, 0].astype(np.int64)
        if info.encoding == RAW_ENCODING:
            layout = self._layout(info)
            if layout is not None:
                rows = _gather_payloads(np.frombuffer(data, np.uint8), offsets, layout.size)
                self.on_rows(info.topic, layout, log_time, rows)
        elif info.encoding == "json":
            objects = []
            for off in offsets.tolist():
                length = U64.unpack_from(data, off + 1)[0]
                objects.append(json.loads(data[off + MESSAGE_DATA : off + 9 + length]))
            self.on_objects(info.topic, log_time, objects)


def each_chunk(path, wanted, on_rows, on_objects, metadata: dict | None = None) -> bool:
    """Read the log (a split log's parts in order) chunk by chunk: ``on_rows(topic, layout, log_time, rows)``
    for each wanted raw channel's messages in a chunk, ``on_objects(topic, log_time, objects)`` for a JSON
    channel's; ``metadata`` gets the records by name. Returns whether a part is truncated."""
    truncated = False
    for part in parts_of(path):
        scanner = _ChunkScanner(part, wanted, on_rows, on_objects)
        scanner.scan()
        if metadata is not None:
            metadata.update(scanner.metadata)
        truncated = truncated or scanner.truncated
    return truncated


@dataclasses.dataclass
class Pass:
    metadata: dict
    truncated: bool
    lost: bool  # the simulator's log line of a lost vehicle (logseries.vehicle_lost)
    seen: set  # the step channels' names that had messages


def _each_step_block(path, on_block, sysid: int | None = None) -> Pass:
    """Walk the log (a split log's parts in order), ``on_block(stamps, rows by name)`` for matched steps
    (``sysid``: that vehicle's channels only)."""
    raw = logread.raw_topics(*NAMES, sysid=sysid)
    state = Pass({}, False, False, set())
    aligner = StepAligner(NAMES, on_block)

    def on_rows(topic, layout, _log_time, rows):
        state.seen.add(layout.name)
        aligner.add(topic, layout, rows)

    def on_objects(topic, _log_time, objects):
        if topic.startswith("/log/") and any("vehicle lost" in str(o.get("message", "")) for o in objects):
            state.lost = True

    wanted = lambda topic: raw(topic) or topic.startswith("/log/")  # noqa: E731
    state.truncated = each_chunk(path, wanted, on_rows, on_objects, state.metadata)
    aligner.finish()
    return state


def _block_series(stamps, rows, layouts, thrust, torque, dt) -> dict:
    tables = {f"/raw/-/-/{n}": Table(f"/raw/-/-/{n}", layouts[n], stamps, r) for n, r in rows.items()}
    return logseries.series_from_contents(Log(Path("-"), False, {}, {}, tables, {}), thrust, torque, dt)


@dataclasses.dataclass
class Streamed:
    metrics: dict
    truncated: bool
    whole: bool  # scored the old way (the module doc says when)
    steps: int


def metrics(
    path,
    settle: float = 10.0,
    tol_pos: float = 0.1,
    tol_deg: float = 1.0,
    lost: bool | None = None,
    scales: tuple[float, float, float] | None = None,
    sysid: int | None = None,
) -> Streamed:
    """:class:`Streamed`: ``metrics.compute`` of the log's series (``lost``: as given, else from the log;
    ``scales``: (thrust full scale, torque full scale, dt) as given, else from the run metadata; ``sysid``: of
    that vehicle's channels, None: of the only source of each, else the first)."""
    from helisitl.analysis.metrics import compute
    from helisitl.analysis.streamed import StreamedMetrics

    counted = {"steps": 0, "after": 0}

    def count(stamps, _rows):
        counted["steps"] += stamps.size
        counted["after"] += int(np.count_nonzero(stamps.astype(np.int64) * 1e-6 >= settle))

    try:
        first = _each_step_block(path, count, sysid)
        missing = [n for n in NAMES if n not in first.seen]
        if missing:
            whose = "" if sysid is None else f" of system {sysid}"
            raise LogError(f"{path}: no {', '.join(missing)} messages{whose} in this log (a heli-sitl run log has "
                           f"/raw/<sys>/<comp>/<NAME> channels for {', '.join(NAMES)})")  # fmt: skip
        if not counted["steps"]:
            raise LogError(f"{path}: no step has all of {', '.join(NAMES)}")
        run = first.metadata.get("heli-sitl.run", {})
        if scales is None and "dt" not in run:
            raise Unstreamable("no dt in the run metadata")
        thrust, torque, dt = scales or (float(run.get("thrust_fullscale", 40000.0)),
                                        float(run.get("torque_fullscale", 20000.0)), float(run["dt"]))  # fmt: skip
        is_lost = first.lost if lost is None else lost
        acc = StreamedMetrics(counted["steps"], counted["after"], dt, settle=settle, tol_pos=tol_pos,
                              tol_deg=tol_deg, torque_max=torque, lost=is_lost)  # fmt: skip
        layouts = {n: layout_by_name(n) for n in NAMES}

        def score(stamps, rows):
            # a log still being written has grown since the count: score the counted steps, not the newer ones
            room = counted["steps"] - scored[0]
            if room <= 0:
                return
            if stamps.size > room:
                stamps, rows = stamps[:room], {n: r[:room] for n, r in rows.items()}
            scored[0] += stamps.size
            acc.add(_block_series(stamps, rows, layouts, thrust, torque, dt))

        scored = [0]

        _each_step_block(path, score, sysid)
        return Streamed(acc.result(), first.truncated, False, counted["steps"])
    except Unstreamable:
        if scales is None:
            series, log = logseries.load(path, sysid=sysid)
        else:
            log = logseries.read_step_channels(path, sysid=sysid)
            series = logseries.series_from_contents(log, *scales)
        if lost is not None:
            series["lost"] = lost
        m = compute(series, settle=settle, tol_pos=tol_pos, tol_deg=tol_deg)
        return Streamed(m, log.truncated, True, len(series["t"]))
