"""mcap's Writer with a thin per-message path: the same file, byte for byte, for a fraction of the CPU.

The ``mcap`` package's ``Writer.add_message`` builds a ``Message`` dataclass per message, writes it through a
``RecordBuilder`` (a ``BytesIO``: five ``struct.pack`` calls, a seek back to fill in the length) and keeps the
chunk's message index as a list of tuples, with the file's statistics updated on the way: ~25 Python calls a
message, the largest part of the live recorder's CPU (a 5-frame control step went through it ~7 times).
:class:`LogWriter` writes the Message record with one ``struct.pack`` into the chunk's ``bytearray`` and
appends the index entry to a per-channel ``array``; the file's statistics are brought up to date once per
chunk, when mcap finishes it. Everything else (chunks, compression, CRCs, summary, metadata) is mcap's own
code: :class:`ChunkBuffer` stands in for mcap's ChunkBuilder with the interface its Writer uses.
tests/test_mcapwriter.py checks that the bytes equal the stock writer's. Measured here (a loaded 2-core
machine, 150-byte messages on 8 channels, zstd chunks of 1 MiB included): ~2 us a message, mcap's own 8-9 us.
"""

from __future__ import annotations

import struct
import sys
from array import array

import mcap.writer
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.writer import Writer

_MESSAGE = struct.Struct("<BQHIQQ")  # opcode, record length, channel id, sequence, log time, publish time
_MESSAGE_FIELDS = 2 + 4 + 8 + 8
_INDEX_HEAD = struct.Struct("<BQHI")  # opcode, record length, channel id, bytes of (log time, offset) entries
_LITTLE = sys.byteorder == "little"
# zstd's level 1 for the chunks: the run log's chunks come out the size of zstandard's default level 3 (43.9 %
# against 44.0 % of the raw chunk, 20 chunks of a paper run's log) in half the CPU (3.8 against 7.9 ms a chunk,
# ~5 us of the recorder's per control frame). mcap's Writer has no option for the level: it calls
# ``zstandard.compress`` of its own module, which is given this one (so every Writer here, the stock one too).
ZSTD_LEVEL = 1


class _ZstdAtLevel:
    """``zstandard`` as mcap's writer uses it, compressing at :data:`ZSTD_LEVEL` (a compressor a chunk: one
    ZstdCompressor must not compress on two threads at once, and making one costs ~0.05 ms a ~1 MiB chunk)."""

    @staticmethod
    def compress(data) -> bytes:
        return zstandard.ZstdCompressor(level=ZSTD_LEVEL).compress(data)


mcap.writer.zstandard = _ZstdAtLevel


class _ChannelIndex:
    """One channel's MessageIndex record in the chunk being filled: (log time, offset) pairs, flat."""

    __slots__ = ("channel_id", "entries")

    def __init__(self, channel_id: int):
        self.channel_id = channel_id
        self.entries = array("Q")

    def write(self, stream: RecordBuilder) -> None:
        entries = self.entries if _LITTLE else _swapped(self.entries)
        data = entries.tobytes()
        stream.write(_INDEX_HEAD.pack(Opcode.MESSAGE_INDEX, 6 + len(data), self.channel_id, len(data)))
        stream.write(data)


def _swapped(entries: array) -> array:
    out = array("Q", entries)
    out.byteswap()
    return out


class ChunkBuffer:
    """What mcap's Writer asks of its ChunkBuilder (``count``, ``end``, ``reset``, ``num_messages``, the start
    and end times, ``message_indices``, ``add_channel``/``add_schema``), over a ``bytearray``."""

    def __init__(self, statistics):
        self.buffer = bytearray()
        self.message_indices: dict[int, _ChannelIndex] = {}
        self._statistics = statistics  # the writer's: brought up to date when a chunk ends

    @property
    def count(self) -> int:
        return len(self.buffer)

    @property
    def num_messages(self) -> int:
        return sum(len(index.entries) for index in self.message_indices.values()) // 2

    @property
    def message_start_time(self) -> int:
        return min((min(index.entries[::2]) for index in self.message_indices.values() if index.entries), default=0)

    @property
    def message_end_time(self) -> int:
        return max((max(index.entries[::2]) for index in self.message_indices.values() if index.entries), default=0)

    def add_channel(self, channel) -> None:
        self._add_record(channel)

    def add_schema(self, schema) -> None:
        self._add_record(schema)

    def _add_record(self, record) -> None:
        builder = RecordBuilder()
        record.write(builder)
        self.buffer += builder.end()

    def end(self) -> bytearray:
        """The chunk's records (mcap compresses them next: any bytes-like will do, so no copy of the megabyte);
        the file's statistics take its messages."""
        self._count_into_statistics()
        data, self.buffer = self.buffer, bytearray()
        return data

    def reset(self) -> None:
        self.message_indices.clear()
        self.buffer = bytearray()

    def _count_into_statistics(self) -> None:
        n = self.num_messages
        if not n:
            return
        s = self._statistics
        start, end = self.message_start_time, self.message_end_time
        s.message_start_time = start if s.message_count == 0 else min(start, s.message_start_time)
        s.message_end_time = max(end, s.message_end_time)
        for channel_id, index in self.message_indices.items():
            s.channel_message_counts[channel_id] += len(index.entries) // 2
        s.message_count += n


class LogWriter(Writer):
    """mcap's Writer whose :meth:`add_message` is the thin path of the module doc when it writes chunks (and
    mcap's own otherwise, or with an mcap whose Writer keeps its state under other names)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        try:
            builder = self._Writer__chunk_builder
            statistics, self._chunk_size = self._Writer__statistics, self._Writer__chunk_size
            self._finalize_chunk = self._Writer__finalize_chunk
        except AttributeError:  # an mcap that keeps these elsewhere: its own path (tests/test_mcapwriter.py fails)
            builder = None
        if builder is None or not hasattr(builder, "message_indices"):  # not chunked, or not mcap's builder
            self.add_message = super().add_message
            return
        self._chunk = ChunkBuffer(statistics)
        self._Writer__chunk_builder = self._chunk

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0) -> None:
        # packed first: a value out of range (or data that is not bytes) raises before anything changed
        record = _MESSAGE.pack(Opcode.MESSAGE, _MESSAGE_FIELDS + len(data), channel_id, sequence, log_time,
                               publish_time) + data  # fmt: skip
        chunk = self._chunk
        buffer = chunk.buffer
        index = chunk.message_indices.get(channel_id)
        if index is None:
            index = chunk.message_indices[channel_id] = _ChannelIndex(channel_id)
        entries = index.entries
        entries.append(log_time)
        entries.append(len(buffer))
        buffer += record
        if len(buffer) > self._chunk_size:
            self._finalize_chunk()
