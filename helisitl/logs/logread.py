"""Fast, tolerant reading of a run log: whole channels at once, raw MAVLink as numpy arrays.

Why not mcap's reader: it builds a Python object per record (~170k records/s here), and a
180 s run holds ~1.84M records (raw + JSON of every frame), so scoring a run that way takes
~25 s. This module walks the file's top-level records itself, decompresses each chunk once,
finds the wanted messages through the message-index records the writer puts after every
chunk, and cuts the MAVLink payloads out of the chunk with numpy fancy indexing; the struct
layouts of :mod:`helisitl.protocol.jsonform` become numpy dtypes, so a channel decodes in one
``view``. Records are parsed as the MCAP specification lays them out (https://mcap.dev/spec);
Channel and Metadata records go through the mcap package's own record classes.

A file without footer (the recorder was killed) reads the same way, up to its last complete
chunk; ``Log.truncated`` says so. A chunk whose message indexes are missing is walked record
by record instead (slower, same result).
"""

from __future__ import annotations

import dataclasses
import io
import json
import mmap
import re
import struct
from pathlib import Path

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile
from mcap.records import Channel as McapChannel
from mcap.records import Metadata as McapMetadata

from helisitl.protocol.frames import HEADER_V1, HEADER_V2, MAGIC_V2
from helisitl.protocol.jsonform import Layout, layout_by_name

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_METADATA, OP_DATA_END = 0x07, 0x0C, 0x0F
MESSAGE_DATA = 1 + 8 + 2 + 4 + 8 + 8  # opcode, length, channel id, sequence, log and publish time
RAW_ENCODING = "mavlink2"

_U8 = struct.Struct("<Q")
_CHUNK_HEAD = struct.Struct("<QQQIxxxx")  # start, end, uncompressed size, crc; then compression string
_INDEX_HEAD = struct.Struct("<HI")


class LogError(Exception):
    """The file is missing, is not an MCAP file, or lacks what was asked for."""


class _Damaged(Exception):
    """A record that does not hold together: the readable part of the file ends before it."""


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


def _parse(record_class, buf, start: int, end: int):
    """A Channel or Metadata record through the mcap package's own parser."""
    try:
        return record_class.read(ReadDataStream(io.BytesIO(bytes(buf[start:end]))))
    except (EndOfFile, struct.error, UnicodeDecodeError) as exc:
        raise _Damaged(record_class.__name__) from exc


def _decompress(compression: str, data, size: int) -> bytes:
    try:
        if compression == "":
            out = bytes(data)
        elif compression == "zstd":
            import zstandard

            out = zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
        elif compression == "lz4":
            import lz4.frame

            out = lz4.frame.decompress(data)
        else:
            raise LogError(f"unknown chunk compression {compression!r}")
    except LogError:
        raise
    except Exception as exc:  # noqa: BLE001 - zstd and lz4 raise their own error types on damaged data
        raise _Damaged("chunk does not decompress") from exc
    if len(out) != size:
        raise _Damaged("chunk has the wrong size")
    return out


def _walk(buf, start: int = 0, end: int | None = None):
    """(opcode, content start, content end) of the records in buf[start:end]; stops at a cut record."""
    end = len(buf) if end is None else end
    pos = start
    while pos + 9 <= end:
        length = _U8.unpack_from(buf, pos + 1)[0]
        content = pos + 9
        if content + length > end:
            return
        yield buf[pos], content, content + length
        pos = content + length


def _message_index(buf, start: int, end: int) -> tuple[int, np.ndarray]:
    """(channel id, entries (n, 2): log_time, offset in the chunk) of a message-index record."""
    if start + 6 > end:
        raise _Damaged("message index")
    channel_id, n_bytes = _INDEX_HEAD.unpack_from(buf, start)
    if n_bytes % 16 or start + 6 + n_bytes > end:
        raise _Damaged("message index")
    return channel_id, np.frombuffer(buf, "<u8", n_bytes // 8, start + 6).reshape(-1, 2).copy()


def _check_offsets(data: bytes, offsets: np.ndarray, channel_id: int) -> None:
    """Every offset points at a whole message record of that channel."""
    chunk = np.frombuffer(data, np.uint8)
    off = offsets.astype(np.int64)
    if off.size and (
        off.max() + MESSAGE_DATA > len(chunk)
        or (chunk[off] != OP_MESSAGE).any()
        or (chunk[off + 9] | (chunk[off + 10].astype(np.int64) << 8) != channel_id).any()
    ):
        raise _Damaged("message index points outside its messages")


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

    def _is_wanted(self, channel: ChannelInfo) -> bool:
        wanted = self._wanted_ids.get(channel.id)
        if wanted is None:
            wanted = self._wanted_ids[channel.id] = self.wanted is None or bool(self.wanted(channel.topic))
        return wanted

    def _add_channel(self, buf, start: int, end: int) -> None:
        record = _parse(McapChannel, buf, start, end)
        if record.id not in self.channels:
            self.channels[record.id] = ChannelInfo(record.id, record.topic, record.message_encoding)

    def scan(self) -> None:
        with open(self.path, "rb") as f:
            if f.read(len(MAGIC)) != MAGIC:
                raise LogError(f"{self.path}: not an MCAP file (no MCAP magic at the start)")
            size = f.seek(0, 2)
            if size <= len(MAGIC):
                return
            with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm:
                view = memoryview(mm)
                try:
                    self._top_level(view)
                finally:
                    view.release()

    def _top_level(self, buf) -> None:
        pending = None  # the last chunk, until its message indexes have been read
        try:
            for opcode, start, end in _walk(buf, len(MAGIC)):
                if opcode == OP_MESSAGE_INDEX and pending is not None:
                    pending[1].update((_message_index(buf, start, end),))
                    continue
                if pending is not None:
                    self._chunk(buf, *pending)
                    pending = None
                if opcode == OP_CHUNK:
                    pending = ((start, end), {})
                elif opcode == OP_CHANNEL:
                    self._add_channel(buf, start, end)
                elif opcode == OP_METADATA:
                    record = _parse(McapMetadata, buf, start, end)
                    self.metadata[record.name] = dict(record.metadata)
                elif opcode == OP_DATA_END:
                    self.truncated = False
                    break
            if pending is not None:
                self._chunk(buf, *pending)
        except (_Damaged, struct.error):  # a killed writer leaves a cut or garbled tail: keep what came before it
            self.truncated = True

    def _chunk(self, buf, span: tuple[int, int], index: dict[int, np.ndarray]) -> None:
        start, end = span
        if end - start < 40:  # shorter than a chunk record's fixed fields
            raise _Damaged("chunk header")
        _t0, _t1, size, _crc = _CHUNK_HEAD.unpack_from(buf, start)
        n = struct.unpack_from("<I", buf, start + 28)[0]
        if start + 40 + n > end:
            raise _Damaged("chunk header")
        compression = bytes(buf[start + 32 : start + 32 + n]).decode(errors="replace")
        records_len = _U8.unpack_from(buf, start + 32 + n)[0]
        data_start = start + 40 + n
        if data_start + records_len > end:
            raise _Damaged("chunk records")
        data = None
        if not index or any(cid not in self.channels for cid in index):
            data = _decompress(compression, buf[data_start : data_start + records_len], size)
            index = self._walk_chunk(data, index)
        for cid, entries in index.items():
            info = self.channels.get(cid)
            if info is None or len(entries) == 0:
                continue
            if data is not None and self._is_wanted(info):
                _check_offsets(data, entries[:, 1], cid)
            times = entries[:, 0]
            info.count += len(entries)
            lo, hi = int(times.min()), int(times.max())
            info.first_ns = lo if info.first_ns is None else min(info.first_ns, lo)
            info.last_ns = hi if info.last_ns is None else max(info.last_ns, hi)
            if not self._is_wanted(info):
                continue
            if data is None:
                data = _decompress(compression, buf[data_start : data_start + records_len], size)
                _check_offsets(data, entries[:, 1], cid)
            self._take(info, data, entries)

    def _walk_chunk(self, data: bytes, index: dict[int, np.ndarray]) -> dict[int, np.ndarray]:
        """Channels defined in the chunk; the message index rebuilt when the file has none for it."""
        rebuilt: dict[int, list] = {}
        for opcode, start, end in _walk(data):
            if opcode == OP_CHANNEL:
                self._add_channel(data, start, end)
            elif opcode == OP_MESSAGE and not index:
                if end - start < MESSAGE_DATA - 9:
                    raise _Damaged("message record")
                cid = struct.unpack_from("<H", data, start)[0]
                log_time = _U8.unpack_from(data, start + 6)[0]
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
                length = _U8.unpack_from(data, off + 1)[0]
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
    """Read a log; ``topics``: None (decode every channel), a predicate on the topic, or a tuple
    of topic prefixes. Channels not wanted are still counted (``Log.channels``)."""
    path = Path(path)
    if not path.is_file():
        raise LogError(f"{path}: no such file")
    if isinstance(topics, tuple | list):
        prefixes = tuple(topics)
        topics = lambda t: t.startswith(prefixes)  # noqa: E731
    scanner = _Scanner(path, topics)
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


def raw_topics(*names: str):
    """A topic predicate: the raw channels of these message names, from any source."""
    wanted = set(names)
    return lambda topic: topic.startswith("/raw/") and topic.rsplit("/", 1)[-1] in wanted
