"""A run log message by message, as ``(topic, log_time_ns, data)``: the raw frame (bytes) on ``mavlink2``
channels, a dict on JSON channels; what the tests, the launcher's checks and the bench scripts walk.

A finished file is read with mcap's seeking reader, in log_time order; one without a valid footer (the
recorder was killed) is streamed up to its last complete record. Whole channels as numpy arrays, for
scoring and plotting, are :mod:`helisitl.logs.logread`'s (``heli-log`` reads that way).
"""

import itertools
import json
from pathlib import Path

from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Message, Metadata
from mcap.stream_reader import StreamReader


class LogReader:
    """Iterates a recorded file as ``(topic, log_time_ns, data)``; ``data`` is the raw frame
    (bytes) on ``mavlink2`` channels and a dict on JSON channels.

    A finished file is read with mcap's seeking reader, in log_time order. A file without
    a valid footer (the recorder was killed) is streamed up to its last complete chunk,
    in file order unless ``order="log_time"`` (then sorted in memory); ``truncated`` is
    True for such a file.
    """

    def __init__(self, path: str | Path, *, topics=None, order: str = "log_time"):
        self.path = Path(path)
        self.truncated = False
        self._metadata: dict[str, dict[str, str]] | None = None
        self._topics = topics
        self._order = order
        self._seekable = self._probe()

    def _probe(self) -> bool:
        try:
            with open(self.path, "rb") as f:
                reader = SeekingReader(f)
                summary = reader.get_summary()
                if summary is None:
                    raise McapError("no summary")
                self._metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            return True
        except Exception:  # noqa: BLE001 - any failure means: read it as a stream
            self.truncated = True
            return False

    @property
    def metadata(self) -> dict[str, dict[str, str]]:
        """Metadata records by name (for a truncated file, found by streaming it once)."""
        if self._metadata is None:
            self._stream(messages=False)
        return self._metadata

    def _wanted(self, topic: str) -> bool:
        if self._topics is None:
            return True
        if callable(self._topics):
            return self._topics(topic)
        return topic.startswith(tuple(self._topics))

    @staticmethod
    def _data(channel, message):
        if channel.message_encoding == "json":
            return json.loads(message.data)
        return bytes(message.data)

    def __iter__(self):
        if self._seekable:
            with open(self.path, "rb") as f:
                reader = SeekingReader(f)
                in_time_order = self._order == "log_time"
                for _schema, channel, message in reader.iter_messages(log_time_order=in_time_order):
                    if self._wanted(channel.topic):
                        yield channel.topic, message.log_time, self._data(channel, message)
            return
        if self._order == "log_time":
            yield from sorted(self._stream(), key=lambda r: r[1])
        else:  # lazily: a reader that stops early (count_messages' at_most) does not read a growing file whole
            yield from self._records()

    def _stream(self, messages: bool = True) -> list:
        return list(self._records(messages))

    def _records(self, messages: bool = True):
        """(topic, log_time, data) of each message of a stream, up to the last complete record; the
        metadata records are known once the stream has been read to its end."""
        metadata = {}
        channels: dict[int, Channel] = {}
        with open(self.path, "rb") as f:
            records = StreamReader(f, skip_magic=False).records
            while True:
                try:
                    record = next(records)
                except Exception:  # noqa: BLE001 - StopIteration, or the garbage tail of a killed writer's file
                    break
                if isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    channel = channels.get(record.channel_id)
                    if messages and channel is not None and self._wanted(channel.topic):
                        yield channel.topic, record.log_time, self._data(channel, record)
                elif isinstance(record, Metadata):
                    metadata[record.name] = dict(record.metadata)
        self._metadata = metadata


def read_messages(path: str | Path, *, topics=None, order: str = "log_time") -> LogReader:
    """Tolerant reader of a recorded file; see :class:`LogReader`.

    ``topics``: None (all), a tuple of topic prefixes, or a predicate on the topic."""
    return LogReader(path, topics=topics, order=order)


def count_messages(path: str | Path, at_most: int | None = None) -> int:
    """Messages in a file, finished or not (a quick check for tests and tools); ``at_most``: stop counting
    there, having read only the start of the file (a growing log of a fast run takes seconds to read whole)."""
    return sum(1 for _ in itertools.islice(read_messages(path, order="file"), at_most))


read_log = read_messages  # its former name (beside logseries.read_log, which reads series): kept for callers
