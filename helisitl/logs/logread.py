"""The one reader of run logs: whole channels at once (raw MAVLink as numpy arrays) or message by message.

Both views walk the file with :mod:`helisitl.logs.mcapfile` (records by their lengths, each chunk
decompressed once, never a Python object per record from mcap's reader), so they agree on what a file
holds, finished or not.

- :func:`read` (``heli-log`` info, plot, report): the wanted channels whole (metrics and export take the same
  scan chunk by chunk instead: :mod:`helisitl.logs.logsteps`). The
  messages are found through the message-index records the writer puts after every chunk and the MAVLink
  payloads cut out of the chunk with numpy fancy indexing; the struct layouts of
  :mod:`helisitl.protocol.jsonform` become numpy dtypes, so a channel decodes in one ``view``. A chunk
  whose message indexes are missing is walked record by record instead (slower, same result). The file's
  pages already scanned are handed back as it goes, so a long log's map does not stay resident.
- :func:`read_messages` / :class:`LogReader` (tests, the launcher's checks, scripts): ``(topic,
  log_time_ns, data)`` in log-time order or as written, memory bounded by a chunk (chunks merged by their
  earliest log time), not by the file's length.

A file without footer (the recorder was killed) reads the same way, up to its last complete chunk;
``Log.truncated`` / ``LogReader.truncated`` say so. Both take a split log (:mod:`helisitl.logs.parts`) as one
log, given its folder or its first part: :func:`read` puts the parts' channels end to end, :class:`LogReader`
merges the parts' messages.
"""

from __future__ import annotations

import dataclasses
import json
import re
import struct
from pathlib import Path

import numpy as np
from mcap.records import Channel as McapChannel
from mcap.records import Metadata as McapMetadata

from helisitl.protocol.frames import HEADER_V1, HEADER_V2, MAGIC_V2
from helisitl.protocol.jsonform import Layout, layout_by_name

from .logmessages import LogReader, count_messages, read_messages  # noqa: F401 - the one reader's names
from .mcapfile import (
    MAGIC,
    MESSAGE_DATA,
    OP_CHANNEL,
    OP_CHUNK,
    OP_DATA_END,
    OP_MESSAGE,
    OP_MESSAGE_INDEX,
    OP_METADATA,
    U64,
    Damaged,
    LogError,
    check_offsets,
    chunk_at,
    decompress,
    hand_back,
    mapped,
    message_at,
    message_index,
    parse,
    topic_predicate,
    walk,
)
from .partnames import parts_of

__all__ = ["MAGIC", "LogError", "Log", "Table", "ChannelInfo", "LogReader", "read", "read_messages",
           "count_messages", "raw_topics", "layout_dtype"]  # fmt: skip

RAW_ENCODING = "mavlink2"


@dataclasses.dataclass
class ChannelInfo:
    id: int
    topic: str
    encoding: str
    count: int = 0
    first_ns: int | None = None
    last_ns: int | None = None


class Table:
    """Every message of one raw MAVLink channel: ``log_time`` (ns), the zero-padded payloads as
    rows of bytes (``payload``) and the same memory as struct items (``items``, field ``i<k>``).

    ``payload`` may be given as a list of row blocks (one per chunk): the reader does, and then the
    whole array is only put together when someone asks for it; :meth:`column` and :meth:`columns`
    take what they need block by block (``heli-log metrics`` needs a fraction of the bytes)."""

    def __init__(self, topic: str, layout: Layout, log_time: np.ndarray, payload):
        self.topic, self.layout, self.log_time = topic, layout, log_time
        self._blocks = payload if isinstance(payload, list) else [payload]
        self._payload = None if isinstance(payload, list) else payload
        self._dtype = layout_dtype(layout)
        self._fields = {f[0]: f for f in layout.fields}

    @property
    def payload(self) -> np.ndarray:
        if self._payload is None:
            self._payload = (np.concatenate(self._blocks) if self._blocks
                             else np.empty((0, self.layout.size), np.uint8))  # fmt: skip
            self._blocks = [self._payload]
        return self._payload

    @property
    def items(self) -> np.ndarray:
        return self.payload.view(self._dtype).ravel()

    def __len__(self) -> int:
        return len(self.log_time)

    @property
    def name(self) -> str:
        return self.layout.name

    def _gather(self, pick) -> np.ndarray:
        parts = [pick(block) for block in self._blocks]
        return parts[0] if len(parts) == 1 else np.concatenate(parts)

    def column(self, field: str) -> np.ndarray:
        """One field: shape (n,) for a scalar, (n, k) for an array; char fields as bytes."""
        _name, _ftype, array_len, idx = self._fields[field]
        item = self._dtype.fields[f"i{idx[0]}"]
        if not array_len:
            return self._gather(lambda b: b[:, item[1] : item[1] + item[0].itemsize].copy().view(item[0]).ravel())
        # an array's items are adjacent and of one type: one slice of the payload bytes
        span = slice(item[1], item[1] + item[0].itemsize * len(idx))
        return self._gather(lambda b: np.ascontiguousarray(b[:, span]).view(item[0]).reshape(len(b), len(idx)))

    def columns(self, fields, rows: np.ndarray | None = None) -> np.ndarray:
        """Several numeric fields side by side as float64 (arrays expanded), shape (n, total); with
        ``rows``, only those rows. Float32 fields (the per-step messages) are one gather from the
        payload bytes viewed as float32, the values the same as field by field."""
        offsets = self._float32_offsets(fields)
        if offsets is not None:
            index = offsets // 4
            picked = self._gather(lambda b: b[:, : b.shape[1] // 4 * 4].view("<f4")[:, index])
            return (picked if rows is None else picked[rows]).astype(np.float64)
        parts = [self.column(f).astype(np.float64).reshape(len(self), -1) for f in fields]
        block = np.hstack(parts) if parts else np.empty((len(self), 0))
        return block if rows is None else block[rows]

    def _float32_offsets(self, fields) -> np.ndarray | None:
        """Byte offsets of every element of ``fields`` if all are 4-byte aligned float32, else None."""
        out = []
        for name in fields:
            for k in self._fields[name][3]:
                item_type, offset = self._dtype.fields[f"i{k}"][:2]
                if item_type != np.dtype("<f4") or offset % 4:
                    return None
                out.append(offset)
        return np.array(out, np.intp)


@dataclasses.dataclass
class Log:
    path: Path
    truncated: bool
    metadata: dict[str, dict[str, str]]
    channels: dict[str, ChannelInfo]  # every channel seen, by topic
    tables: dict[str, Table]  # the wanted raw channels
    json: dict[str, list[tuple[int, dict]]]  # the wanted JSON channels: (log_time ns, object)

    @property
    def run(self) -> dict[str, str]:
        return self.metadata.get("heli-sitl.run", {})

    def time_range_ns(self) -> tuple[int, int] | None:
        firsts = [c.first_ns for c in self.channels.values() if c.first_ns is not None]
        lasts = [c.last_ns for c in self.channels.values() if c.last_ns is not None]
        return (min(firsts), max(lasts)) if firsts else None

    def raw(self, name: str, source: str | None = None) -> Table | None:
        """The wanted raw channel of message ``name`` (from ``source`` "s/c" if given)."""
        for topic, table in self.tables.items():
            parts = topic.split("/")
            if parts[-1] == name and (source is None or f"{parts[2]}/{parts[3]}" == source):
                return table
        return None


_FORMAT_CODES = {"B": "u1", "b": "i1", "H": "<u2", "h": "<i2", "I": "<u4", "i": "<i4", "Q": "<u8", "q": "<i8",
                 "f": "<f4", "d": "<f8", "c": "S1", "?": "u1"}  # fmt: skip
_dtypes: dict[str, np.dtype] = {}


def layout_dtype(layout: Layout) -> np.dtype:
    """The packed numpy dtype of a payload; field ``i<k>`` is struct item k (a char array is one item)."""
    fmt = layout.unpacker.format
    dtype = _dtypes.get(fmt)
    if dtype is None:
        types = []  # one numpy type per struct item
        for count, code in re.findall(r"(\d*)([a-zA-Z?])", fmt.lstrip("<=")):
            n = int(count) if count else 1
            types += [f"S{n}"] if code == "s" else [_FORMAT_CODES[code]] * n
        fields = [(f"i{k}", t) for k, t in enumerate(types)]
        dtype = np.dtype(fields)
        assert dtype.itemsize == layout.size, (layout.name, fmt)
        _dtypes[fmt] = dtype
    return dtype


def _gather_payloads(chunk: np.ndarray, offsets: np.ndarray, size: int) -> np.ndarray:
    """The payloads of the frames at these message offsets as rows of ``size`` bytes, zero padded
    (MAVLink 2 trims trailing zeros): fixed-width windows of the chunk, the bytes past each
    payload's length cleared."""
    frame = offsets.astype(np.int64) + MESSAGE_DATA
    start = frame + np.where(chunk[frame] == MAGIC_V2, HEADER_V2, HEADER_V1)
    length = np.minimum(chunk[frame + 1], size)
    if start.max() + size > len(chunk):  # a window would run off the end of the chunk
        chunk = np.concatenate((chunk, np.zeros(size, np.uint8)))
    # every window of ``size`` bytes of the chunk (a view, as sliding_window_view makes it, for less
    # overhead per call), then the wanted ones: a copy, by fancy indexing
    windows = np.ndarray((len(chunk) - size + 1, size), np.uint8, chunk, 0, (1, 1))
    rows = windows[start]
    short = np.flatnonzero(length < size)  # trimmed payloads: few, and only they need clearing
    if short.size:
        cut = rows[short]
        cut[np.arange(size) >= length[short, None]] = 0
        rows[short] = cut
    return rows


class _Scanner:
    def __init__(self, path: Path, wanted):
        self.path, self.wanted = path, wanted
        self.channels: dict[int, ChannelInfo] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.parts: dict[int, list] = {}  # channel id -> [(log_time, items or objects)] per chunk
        self.layouts: dict[int, Layout | None] = {}
        self._wanted_ids: dict[int, bool] = {}
        self.truncated = True
        self._dropped = 0  # bytes of the file's map handed back (mcapfile.hand_back)

    def _is_wanted(self, channel: ChannelInfo) -> bool:
        wanted = self._wanted_ids.get(channel.id)
        if wanted is None:
            wanted = self._wanted_ids[channel.id] = self.wanted is None or bool(self.wanted(channel.topic))
        return wanted

    def _add_channel(self, buf, start: int, end: int) -> None:
        record = parse(McapChannel, buf, start, end)
        if record.id not in self.channels:
            self.channels[record.id] = ChannelInfo(record.id, record.topic, record.message_encoding)

    def scan(self) -> None:
        with mapped(self.path) as buf:
            self._top_level(buf)

    def _top_level(self, buf) -> None:
        pending = None  # the last chunk, until its message indexes have been read
        try:
            for opcode, start, end in walk(buf, len(MAGIC)):
                if opcode == OP_MESSAGE_INDEX and pending is not None:
                    pending[1].update((message_index(buf, start, end),))
                    continue
                if pending is not None:
                    self._chunk(buf, *pending)
                    pending = None
                if opcode == OP_CHUNK:
                    pending = ((start, end), {})
                elif opcode == OP_CHANNEL:
                    self._add_channel(buf, start, end)
                elif opcode == OP_METADATA:
                    record = parse(McapMetadata, buf, start, end)
                    self.metadata[record.name] = dict(record.metadata)
                elif opcode == OP_DATA_END:
                    self.truncated = False
                    break
            if pending is not None:
                self._chunk(buf, *pending)
        except (Damaged, struct.error):  # a killed writer leaves a cut or garbled tail: keep what came before it
            self.truncated = True

    def _chunk(self, buf, span: tuple[int, int], index: dict[int, np.ndarray]) -> None:
        self._dropped = hand_back(buf, self._dropped, span[0])  # read: not this process's to keep
        chunk = chunk_at(buf, *span)
        data = None
        if not index or any(cid not in self.channels for cid in index):
            data = decompress(buf, chunk)
            index = self._walk_chunk(data, index)
        for cid, entries in index.items():
            info = self.channels.get(cid)
            if info is None or len(entries) == 0:
                continue
            if data is not None and self._is_wanted(info):
                check_offsets(data, entries[:, 1], cid)
            times = entries[:, 0]
            info.count += len(entries)
            lo, hi = int(times.min()), int(times.max())
            info.first_ns = lo if info.first_ns is None else min(info.first_ns, lo)
            info.last_ns = hi if info.last_ns is None else max(info.last_ns, hi)
            if not self._is_wanted(info):
                continue
            if data is None:
                data = decompress(buf, chunk)
                check_offsets(data, entries[:, 1], cid)
            self._take(info, data, entries)

    def _walk_chunk(self, data: bytes, index: dict[int, np.ndarray]) -> dict[int, np.ndarray]:
        """Channels defined in the chunk; the message index rebuilt when the file has none for it."""
        rebuilt: dict[int, list] = {}
        for opcode, start, end in walk(data):
            if opcode == OP_CHANNEL:
                self._add_channel(data, start, end)
            elif opcode == OP_MESSAGE and not index:
                cid, log_time, _payload = message_at(data, start, end)
                rebuilt.setdefault(cid, []).append((log_time, start - 9))
        if index:
            return index
        return {cid: np.array(v, dtype=np.uint64).reshape(-1, 2) for cid, v in rebuilt.items()}

    def _take(self, info: ChannelInfo, data: bytes, entries: np.ndarray) -> None:
        offsets = entries[:, 1]
        if info.encoding == RAW_ENCODING:
            layout = self._layout(info)
            if layout is None:
                return
            rows = _gather_payloads(np.frombuffer(data, np.uint8), offsets, layout.size)
            self.parts.setdefault(info.id, []).append((entries[:, 0].astype(np.int64), rows))
        elif info.encoding == "json":
            objects = []
            for off in offsets.tolist():
                length = U64.unpack_from(data, off + 1)[0]
                objects.append(json.loads(data[off + MESSAGE_DATA : off + 9 + length]))
            self.parts.setdefault(info.id, []).append((entries[:, 0].astype(np.int64), objects))

    def _layout(self, info: ChannelInfo) -> Layout | None:
        if info.id not in self.layouts:
            try:
                self.layouts[info.id] = layout_by_name(info.topic.rsplit("/", 1)[-1])
            except KeyError:
                self.layouts[info.id] = None  # a message outside the dialect: counted, not decoded
        return self.layouts[info.id]


def read(path, topics=None) -> Log:
    """Read a log, one file or a split log's set of parts (its folder or first part, :mod:`.parts`: one log, the parts'
    channels put end to end); ``topics``: None (decode every channel), a predicate on the topic, or a tuple
    of topic prefixes. Channels not wanted are still counted (``Log.channels``)."""
    paths = parts_of(path)
    if len(paths) == 1:
        return _read_file(paths[0], topics)
    return _joined(Path(path), [_read_file(p, topics) for p in paths])


def _joined(path: Path, logs: list[Log]) -> Log:
    """The parts of one split log as one: the channels by topic, end to end in part order; metadata records by
    name, a later part's over an earlier's (the recorder's summary is in the last); truncated if any part is."""
    metadata: dict[str, dict[str, str]] = {}
    channels: dict[str, ChannelInfo] = {}
    blocks: dict[str, tuple] = {}  # topic -> (layout, [log_time arrays], [row blocks])
    objects: dict[str, list] = {}
    for log in logs:
        metadata.update(log.metadata)
        for topic, info in log.channels.items():
            have = channels.get(topic)
            if have is None:
                channels[topic] = dataclasses.replace(info)
                continue
            have.count += info.count
            firsts = [t for t in (have.first_ns, info.first_ns) if t is not None]
            lasts = [t for t in (have.last_ns, info.last_ns) if t is not None]
            have.first_ns, have.last_ns = (min(firsts) if firsts else None), (max(lasts) if lasts else None)
        for topic, table in log.tables.items():
            entry = blocks.setdefault(topic, (table.layout, [], []))
            entry[1].append(table.log_time)
            entry[2].extend(table._blocks)
        for topic, entries in log.json.items():
            objects.setdefault(topic, []).extend(entries)
    tables = {topic: Table(topic, layout, np.concatenate(times), rows)
              for topic, (layout, times, rows) in blocks.items()}  # fmt: skip
    return Log(path, any(log.truncated for log in logs), metadata, channels, tables, objects)


def _read_file(path, topics=None) -> Log:
    path = Path(path)
    scanner = _Scanner(path, None if topics is None else topic_predicate(topics))
    scanner.scan()
    tables, objects = {}, {}
    for cid, parts in scanner.parts.items():
        info = scanner.channels[cid]
        log_time = np.concatenate([p[0] for p in parts])
        if info.encoding == RAW_ENCODING:  # the row blocks, put together only if asked for (Table)
            tables[info.topic] = Table(info.topic, scanner.layouts[cid], log_time, [p[1] for p in parts])
        else:
            objects[info.topic] = list(zip(log_time.tolist(), [o for p in parts for o in p[1]], strict=True))
    return Log(path, scanner.truncated, scanner.metadata, {c.topic: c for c in scanner.channels.values()},
               tables, objects)  # fmt: skip


def raw_topics(*names: str, sysid: int | None = None):
    """A topic predicate: the raw channels of these message names, from any source (``sysid``: of that system's
    components only, ``/raw/<sysid>/<compid>/<NAME>``: one vehicle of a fleet's log)."""
    wanted = set(names)
    if sysid is None:
        return lambda topic: topic.startswith("/raw/") and topic.rsplit("/", 1)[-1] in wanted
    prefix = f"/raw/{sysid}/"
    return lambda topic: topic.startswith(prefix) and topic.rsplit("/", 1)[-1] in wanted
