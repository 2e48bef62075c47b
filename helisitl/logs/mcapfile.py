"""The records of an MCAP file, walked without mcap's reader: the one parser under :mod:`helisitl.logs.logread`.

Why not mcap's reader: it builds a Python object per record (~170k records/s here), and a 180 s run holds
hundreds of thousands of records; walking the file's records by their lengths, decompressing each chunk
once and cutting messages out of it by offset is many times faster, and reads a file without footer (the
recorder was killed) the same way, up to its last complete record. Records are parsed as the MCAP
specification lays them out (https://mcap.dev/spec); Channel and Metadata records go through the mcap
package's own record classes.

The file is memory-mapped and walked record by record, one chunk decompressed at a time, so what a reader
holds is bounded by what it keeps, not by the file's length.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import mmap
import struct
from pathlib import Path

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_METADATA, OP_DATA_END = 0x07, 0x0C, 0x0F
MESSAGE_DATA = 1 + 8 + 2 + 4 + 8 + 8  # opcode, length, channel id, sequence, log and publish time

U64 = struct.Struct("<Q")
_CHUNK_HEAD = struct.Struct("<QQQIxxxx")  # start, end, uncompressed size, crc; then compression string
_MESSAGE_HEAD = struct.Struct("<HIQ")  # channel id, sequence, log time
INDEX_HEAD = struct.Struct("<HI")  # a message index: channel id, bytes of entries


class LogError(Exception):
    """The file is missing, is not an MCAP file, or lacks what was asked for."""


class Damaged(Exception):
    """A record that does not hold together: the readable part of the file ends before it."""


@dataclasses.dataclass(frozen=True)
class Chunk:
    """Where one chunk record's compressed records lie in the file, and how to unpack them."""

    offset: int  # of the chunk record in the file (its opcode)
    start_ns: int  # the earliest log time of its messages
    compression: str
    data: slice  # the compressed records, in the file
    size: int  # uncompressed


def topic_predicate(topics):
    """None (every topic), a predicate on the topic, or a tuple/list of topic prefixes, as one predicate."""
    if topics is None:
        return lambda _topic: True
    if isinstance(topics, tuple | list):
        prefixes = tuple(topics)
        return lambda topic: topic.startswith(prefixes)
    return topics


@contextlib.contextmanager
def mapped(path: Path, tolerant: bool = False):
    """The file's bytes as a memoryview of a read-only map; LogError if it is missing or not MCAP. With
    ``tolerant``, a file not (yet) starting with the MCAP magic reads as empty (a log being created) and a
    missing one raises FileNotFoundError, as opening it would."""
    if not tolerant and not path.is_file():
        raise LogError(f"{path}: no such file")
    with open(path, "rb") as f:
        if f.read(len(MAGIC)) != MAGIC:
            if not tolerant:
                raise LogError(f"{path}: not an MCAP file (no MCAP magic at the start)")
            yield memoryview(b"")
            return
        if f.seek(0, 2) <= len(MAGIC):
            yield memoryview(MAGIC)
            return
        with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm:
            view = memoryview(mm)
            try:
                yield view
            finally:
                view.release()


HAND_BACK_BYTES = 16 << 20  # bytes of a map read between two hand-backs of its pages (hand_back)


def hand_back(buf, done: int, offset: int) -> int:
    """Give the pages of the map behind ``buf`` before ``offset`` back to the system once ``HAND_BACK_BYTES``
    more have been read since ``done`` (they stay in the page cache while it can keep them), so scanning a long
    log does not keep its map as resident memory; returns how far they are given back. A no-op for bytes."""
    mm = getattr(buf, "obj", None)
    end = offset // mmap.PAGESIZE * mmap.PAGESIZE
    if isinstance(mm, mmap.mmap) and end - done >= HAND_BACK_BYTES and hasattr(mmap, "MADV_DONTNEED"):
        mm.madvise(mmap.MADV_DONTNEED, done, end - done)
        return end
    return done


def parse(record_class, buf, start: int, end: int):
    """A Channel or Metadata record through the mcap package's own parser."""
    try:
        return record_class.read(ReadDataStream(io.BytesIO(bytes(buf[start:end]))))
    except (EndOfFile, struct.error, UnicodeDecodeError) as exc:
        raise Damaged(record_class.__name__) from exc


def walk(buf, start: int = 0, end: int | None = None):
    """(opcode, content start, content end) of the records in buf[start:end]; stops at a cut record."""
    end = len(buf) if end is None else end
    pos = start
    while pos + 9 <= end:
        length = U64.unpack_from(buf, pos + 1)[0]
        content = pos + 9
        if content + length > end:
            return
        yield buf[pos], content, content + length
        pos = content + length


def chunk_at(buf, start: int, end: int) -> Chunk:
    """The chunk record whose content is buf[start:end]."""
    if end - start < 40:  # shorter than a chunk record's fixed fields
        raise Damaged("chunk header")
    t0, _t1, size, _crc = _CHUNK_HEAD.unpack_from(buf, start)
    n = struct.unpack_from("<I", buf, start + 28)[0]
    if start + 40 + n > end:
        raise Damaged("chunk header")
    compression = bytes(buf[start + 32 : start + 32 + n]).decode(errors="replace")
    records_len = U64.unpack_from(buf, start + 32 + n)[0]
    data_start = start + 40 + n
    if data_start + records_len > end:
        raise Damaged("chunk records")
    return Chunk(start - 9, t0, compression, slice(data_start, data_start + records_len), size)


def decompress(buf, chunk: Chunk) -> bytes:
    """The chunk's records, uncompressed; Damaged if they do not unpack to the size it states."""
    data = buf[chunk.data]
    try:
        if chunk.compression == "":
            out = bytes(data)
        elif chunk.compression == "zstd":
            import zstandard

            out = zstandard.ZstdDecompressor().decompress(data, max_output_size=chunk.size)
        elif chunk.compression == "lz4":
            import lz4.frame

            out = lz4.frame.decompress(data)
        else:
            raise LogError(f"unknown chunk compression {chunk.compression!r}")
    except LogError:
        raise
    except Exception as exc:  # noqa: BLE001 - zstd and lz4 raise their own error types on damaged data
        raise Damaged("chunk does not decompress") from exc
    if len(out) != chunk.size:
        raise Damaged("chunk has the wrong size")
    return out


def message_at(data: bytes, start: int, end: int) -> tuple[int, int, bytes]:
    """(channel id, log time, payload) of the message record whose content is data[start:end]."""
    if end - start < MESSAGE_DATA - 9:
        raise Damaged("message record")
    channel_id, _sequence, log_time = _MESSAGE_HEAD.unpack_from(data, start)
    return channel_id, log_time, data[start + MESSAGE_DATA - 9 : end]


def message_index(buf, start: int, end: int) -> tuple[int, np.ndarray]:
    """(channel id, entries (n, 2): log_time, offset in the chunk) of a message-index record."""
    if start + 6 > end:
        raise Damaged("message index")
    channel_id, n_bytes = INDEX_HEAD.unpack_from(buf, start)
    if n_bytes % 16 or start + 6 + n_bytes > end:
        raise Damaged("message index")
    return channel_id, np.frombuffer(buf, "<u8", n_bytes // 8, start + 6).reshape(-1, 2).copy()


def check_offsets(data: bytes, offsets: np.ndarray, channel_id: int) -> None:
    """Every offset points at a whole message record of that channel."""
    chunk = np.frombuffer(data, np.uint8)
    off = offsets.astype(np.int64)
    if off.size and (
        off.max() + MESSAGE_DATA > len(chunk)
        or (chunk[off] != OP_MESSAGE).any()
        or (chunk[off + 9] | (chunk[off + 10].astype(np.int64) << 8) != channel_id).any()
    ):
        raise Damaged("message index points outside its messages")
