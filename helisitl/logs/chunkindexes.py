"""The MCAP writer's chunk indexes, kept as the bytes of their records rather than as Python objects.

An indexed MCAP file ends with a summary that holds one ChunkIndex record per chunk, so the writer keeps them
all until the file is finished. The ``mcap`` package keeps each as a dataclass with a dict of the chunk's
channels (two ints per channel): ~50-200 Python objects a chunk. The recorder finishes a chunk at least once
per wall second, so over a long run that was the recorder's steady growth (+60 objects a second, ~10 MB a
wall hour in a soak). :func:`compact_chunk_indexes` makes a writer serialize each index as it is made into one
growing buffer (~10 bytes a channel of the chunk, nothing per object): the same summary bytes at the end."""

from __future__ import annotations

from mcap.data_stream import RecordBuilder
from mcap.writer import Writer

_ATTRIBUTE = "_Writer__chunk_indices"  # mcap's Writer: the list its finish() writes into the summary


class CompactChunkIndexes:
    """Stands in for the writer's list: ``append`` serializes a ChunkIndex; iterating (the writer's finish)
    gives one record that writes them all, in order."""

    __slots__ = ("_data", "count")

    def __init__(self):
        self._data = bytearray()
        self.count = 0

    def append(self, index) -> None:
        builder = RecordBuilder()
        index.write(builder)
        self._data += builder.end()
        self.count += 1

    @property
    def nbytes(self) -> int:
        return len(self._data)

    def __len__(self) -> int:
        return self.count

    def __iter__(self):
        if self.count:
            yield self

    def write(self, stream: RecordBuilder) -> None:
        stream.write(bytes(self._data))


def compact_chunk_indexes(writer: Writer) -> Writer:
    """``writer`` keeping its chunk indexes compact (module doc); unchanged if this mcap version keeps them
    elsewhere (tests/test_logmemory.py fails then, so the growth does not come back unnoticed)."""
    if isinstance(getattr(writer, _ATTRIBUTE, None), list) and not getattr(writer, _ATTRIBUTE):
        setattr(writer, _ATTRIBUTE, CompactChunkIndexes())
    return writer
