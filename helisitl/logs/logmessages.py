"""The message-by-message view of :mod:`helisitl.logs.logread`: ``(topic, log_time_ns, data)`` in log-time
order or as written, memory bounded by a chunk (chunks merged by their earliest log time), not by the file's
length; a split log (its folder or first part) reads as one. Imported through :mod:`helisitl.logs.logread`.
"""

from __future__ import annotations

import heapq
import itertools
import json
import struct
from pathlib import Path

from mcap.records import Channel as McapChannel
from mcap.records import Metadata as McapMetadata

from .mcapfile import (
    MAGIC,
    OP_CHANNEL,
    OP_CHUNK,
    OP_DATA_END,
    OP_FOOTER,
    OP_MESSAGE,
    OP_METADATA,
    Damaged,
    chunk_at,
    decompress,
    hand_back,
    mapped,
    message_at,
    parse,
    topic_predicate,
    walk,
)
from .partnames import parts_of

_FOOTER_TAIL = 1 + 8 + 20 + len(MAGIC)  # the footer record (opcode, length, three fields) and the closing magic


class LogReader:
    """Iterates a recorded file as ``(topic, log_time_ns, data)``; ``data`` is the raw frame (bytes) on
    ``mavlink2`` channels and a dict on JSON channels.

    In log_time order (ties in file order), or as written with ``order="file"``. A file without a valid
    footer (the recorder was killed) reads the same way up to its last complete chunk; ``truncated`` is
    True for it. Memory is bounded by the chunks whose time spans overlap, not by the file's length: the
    chunks are merged by their earliest log time, each decompressed when its turn comes.

    A split log (its folder or first part, :mod:`.parts`) reads as one: the parts' messages merged by log time
    (ties in part order) or part after part; metadata records by name, a later part's over an earlier's;
    ``truncated`` if any part is.
    """

    def __init__(self, path: str | Path, *, topics=None, order: str = "log_time", _one_file: bool = False):
        self.path = Path(path)
        self._wanted = topic_predicate(topics)
        self._order = order
        self._channels: dict[int, McapChannel] = {}
        self.metadata: dict[str, dict[str, str]] = {}  # Metadata records by name
        self.truncated = True
        self._parts: list[LogReader] | None = None
        self._unknown = 0  # messages of a channel not defined before them (skipped)
        if not self.path.exists():
            return  # reading it raises FileNotFoundError (a caller may wait for the file to appear)
        paths = [self.path] if _one_file else parts_of(self.path)
        if len(paths) > 1 or paths[0] != self.path:
            self._parts = [LogReader(p, topics=topics, order=order, _one_file=True) for p in paths]
            for part in self._parts:
                self.metadata.update(part.metadata)
            self.truncated = any(part.truncated for part in self._parts)
            return
        with mapped(self.path, tolerant=True) as buf:
            done = 0
            for offset, *_ in self._top_level(buf, keep_metadata=True):
                done = hand_back(buf, done, offset)  # its message indexes: a third of a long log, touched once
            self.truncated = not (self._finished and _has_footer(buf))

    def _top_level(self, buf, keep_metadata: bool = False):
        """The file's chunks and unchunked messages (as ``(offset, opcode, start, end)``), up to the data end or
        the first damaged record; channels defined at the top level are noted on the way."""
        self._finished = False
        try:
            for opcode, start, end in walk(buf, len(MAGIC)):
                if opcode == OP_CHANNEL:
                    self._note_channel(buf, start, end)
                elif opcode == OP_METADATA and keep_metadata:
                    record = parse(McapMetadata, buf, start, end)
                    self.metadata[record.name] = dict(record.metadata)
                elif opcode in (OP_CHUNK, OP_MESSAGE):
                    yield start - 9, opcode, start, end
                elif opcode == OP_DATA_END:
                    self._finished = True
                    return
        except (Damaged, struct.error):  # a killed writer leaves a cut or garbled tail: keep what came before it
            return

    def _note_channel(self, buf, start: int, end: int) -> None:
        record = parse(McapChannel, buf, start, end)
        self._channels.setdefault(record.id, record)

    def _message(self, data, start: int, end: int):
        """(topic, log_time, data) of a wanted message record, else None."""
        channel_id, log_time, payload = message_at(data, start, end)
        channel = self._channels.get(channel_id)
        if channel is None:
            self._unknown += 1  # a channel not defined (yet): see _in_time_order
            return None
        if not self._wanted(channel.topic):
            return None
        if channel.message_encoding == "json":
            return channel.topic, log_time, json.loads(payload)
        return channel.topic, log_time, bytes(payload)

    def _records(self, buf, opcode: int, start: int, end: int):
        """(position in the chunk, message) of the wanted messages of one top-level record, in file order."""
        if opcode == OP_MESSAGE:
            records, data = [(OP_MESSAGE, start, end)], buf
        else:
            data = decompress(buf, chunk_at(buf, start, end))
            records = walk(data)
        for index, (inner, first, last) in enumerate(records):
            if inner == OP_CHANNEL:
                self._note_channel(data, first, last)
            elif inner == OP_MESSAGE:
                message = self._message(data, first, last)
                if message is not None:
                    yield index, message

    def _in_file_order(self, buf):
        try:
            for _offset, opcode, start, end in self._top_level(buf):
                for _index, message in self._records(buf, opcode, start, end):
                    yield message
        except (Damaged, struct.error):  # a chunk that does not unpack: the readable part ends before it
            self.truncated = True

    def _in_time_order(self, buf):
        """A merge of the chunks by their earliest log time, then of their messages by (log time, chunk offset,
        position): the order of mcap's own reader, with one chunk's messages in the queue at a time unless
        chunks overlap in time.

        A Channel record comes before its first message in the file, not in time: a chunk read ahead of its
        turn in the file (its earliest time is before an earlier chunk's) may use a channel an earlier chunk
        defines. When one does, the earlier chunks' channels are noted and the chunk read again
        (:meth:`_channels_before`; without it, its messages of that channel were skipped)."""
        queue, records = [], []
        try:
            for offset, opcode, start, end in self._top_level(buf):
                first_ns = chunk_at(buf, start, end).start_ns if opcode == OP_CHUNK else message_at(buf, start, end)[1]
                queue.append((first_ns, offset, -1, len(records)))
                records.append((opcode, start, end))
            heapq.heapify(queue)
            noted = [0]  # the records before this one have had their channels noted
            while queue:
                _t, offset, index, item = heapq.heappop(queue)
                if index >= 0:
                    yield item
                    continue
                unknown = self._unknown
                messages = list(self._records(buf, *records[item]))
                if self._unknown > unknown and noted[0] < item:
                    self._channels_before(buf, records, item, noted)
                    messages = list(self._records(buf, *records[item]))
                for position, message in messages:
                    heapq.heappush(queue, (message[1], offset, position, message))
        except (Damaged, struct.error):  # a chunk that does not unpack: the readable part ends before it
            self.truncated = True

    def _channels_before(self, buf, records, k: int, noted: list) -> None:
        """Note the channels the records before ``records[k]`` define (those chunks decompressed once more)."""
        for opcode, start, end in records[noted[0] : k]:
            if opcode == OP_CHUNK:
                data = decompress(buf, chunk_at(buf, start, end))
                for inner, first, last in walk(data):
                    if inner == OP_CHANNEL:
                        self._note_channel(data, first, last)
        noted[0] = max(noted[0], k + 1)

    def __iter__(self):
        if self._parts is not None:
            if self._order == "log_time":
                yield from heapq.merge(*self._parts, key=lambda message: message[1])
            else:
                yield from itertools.chain.from_iterable(self._parts)
            self.truncated = any(part.truncated for part in self._parts)  # a chunk found damaged on the way
            return
        with mapped(self.path, tolerant=True) as buf:
            yield from (self._in_time_order(buf) if self._order == "log_time" else self._in_file_order(buf))


def _has_footer(buf) -> bool:
    """The file ends with a footer record and the closing magic (what mcap's seeking reader needs)."""
    tail = len(buf) - _FOOTER_TAIL
    return tail > len(MAGIC) and bytes(buf[-len(MAGIC) :]) == MAGIC and buf[tail] == OP_FOOTER


def read_messages(path: str | Path, *, topics=None, order: str = "log_time") -> LogReader:
    """Tolerant reader of a recorded file, message by message; see :class:`LogReader`.

    ``topics``: None (all), a tuple of topic prefixes, or a predicate on the topic."""
    return LogReader(path, topics=topics, order=order)


def count_messages(path: str | Path, at_most: int | None = None) -> int:
    """Messages in a file, finished or not (a quick check for tests and tools); ``at_most``: stop counting
    there, having read only the start of the file (a growing log of a fast run takes seconds to read whole)."""
    return sum(1 for _ in itertools.islice(read_messages(path, order="file"), at_most))
